"""What a command-line run records of itself with its results (taoreg.output.Provenance):
the versions, the command line, every option in effect with its source, and each input
file's path and SHA-256, in summary.json (`provenance`) and at the head of taoreg.log; and
options_used.opts, which repeats the run when it is given back alone (`-options_file`).

An option's source is where the start read it (taoreg.app.startup.STARTED, from
taoreg.app.sources): "command line", "options file run.opts, line 3", "PETSC_OPTIONS", ...;
an option of the table that the run read and nobody gave is "default".  options_used.opts
holds every -taoreg_ option the run read (a default that is computed from the data, as the
tissue label's, stays unwritten: the same data compute it again) and every PETSc option
given, each with its source as a comment, with relative paths made absolute.  A value an
options file cannot hold (a '#' or a double quote in it) is written commented out, saying so.
Every value written reads back as the value the run had (a default path made absolute; an
empty list of names, which no value says, left out).

Collective: the options read are gathered from every rank (rank 0 alone reads some); the
inputs' record is rank 0's.
"""
import os
import platform
import shlex
import sys
import time

from .. import output
from ..errors import printable
from ..version import __version__
from .startup import STARTED

OPTIONS_USED = "options_used.opts"
# Options whose values are lists of files (the other file options are of kind "path")
FILE_LISTS = {"reference_surfaces": "namemap", "landmark_pairs": "list"}


def source(where):
    """How the record names where an option was given ('' is the command line)."""
    return "command line" if where == "" else where


def value_text(value, kind=None):
    """A default as an option's value ('10.0,3:30.0', '1', 'none'), one that the option of
    this kind reads back as the same value; None for no value (an empty list is 'none' for
    labels only: as strings it would read back as the name 'none')."""
    if value is None:
        return None
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        if not value:
            return None
        return ",".join(value_text(v) if k is None else f"{k}:{value_text(v)}" for k, v in value.items())
    if isinstance(value, tuple):
        return ",".join(value_text(v) for v in value) if value else "none" if kind == "labels" else None
    return str(value)


def absolute(name, kind, text):
    """text, a given value, with the files it names made absolute (PETSc reads a relative
    name from the current folder: the record repeats from any)."""
    if not text:
        return text
    if kind == "path":
        return os.path.abspath(text)
    if FILE_LISTS.get(name) == "namemap":
        return ",".join(f"{k}:{os.path.abspath(v.strip())}" for k, _, v in (t.partition(":") for t in text.split(","))
                        if v.strip())
    if FILE_LISTS.get(name) == "list":
        return ",".join(os.path.abspath(t.strip()) for t in text.split(",") if t.strip())
    return text


def options_in_effect(comm, opts):
    """[(option, value text or None, source, given)]: the -taoreg_ options the run read (on
    any rank), in the table's order, then the PETSc options given."""
    read = set().union(*comm.allgather(set(opts.read)))
    given = STARTED["options"]
    if given is None:  # not started by taoreg.app.startup (a test calling the app): the database's
        given = {k.lower(): (k, v or None, "given") for k, v in opts.db.getAll().items()}
    out = []
    for name, opt in opts.table.items():
        key = opts.prefix + name
        if name not in read:
            continue
        if key.lower() in given:
            _, value, where = given[key.lower()]
            out.append(("-" + key, absolute(name, opt.kind, value), source(where), True))
        elif opts.db.hasName(key):  # set in the database by a caller, not by a source the start read
            out.append(("-" + key, absolute(name, opt.kind, opts.db.getString(key, "") or None), "given", True))
        else:
            value = absolute(name, opt.kind, value_text(opt.default, opt.kind))  # "out" too
            computed = f"default: {opt.default_text}" if value is None and opt.default_text else "default"
            out.append(("-" + key, value, computed, False))
    for lower, (name, value, where) in given.items():
        if not lower.startswith(opts.prefix.lower()):
            out.append(("-" + name, value, source(where), True))
    return out


def versions():
    import numpy
    import petsc4py
    from petsc4py import PETSc

    return {"taoreg": __version__, "petsc4py": petsc4py.__version__,
            "PETSc": ".".join(map(str, PETSc.Sys.getVersion())), "numpy": numpy.__version__,
            "Python": platform.python_version()}


def options_file(options, argv, when):
    """The text of options_used.opts."""
    lines = [f"# {OPTIONS_USED}: the options of the taoreg {__version__} run of {when}; given back alone,",
             f"#   python -m taoreg -options_file {OPTIONS_USED}",
             "# repeats it (relative paths were made absolute; each option's source follows it).",
             f"# The command line was: {printable(shlex.join(argv), None)}"]
    for name, value, where, given in options:
        if value is None and not given:
            continue  # a default computed from the data, or one no value says (an empty list of names)
        line = name if value is None else f'{name} "{value}"' if any(c.isspace() for c in value) else f"{name} {value}"
        note = printable(where, None).replace("#", "")
        if value is not None and ("#" in value or '"' in value or not value.isprintable()):
            lines.append(f"# {printable(line, None)}  (not repeatable in an options file: {note})")
        else:
            lines.append(f"{line}  # {note}")
    return "\n".join(lines) + "\n"


def log_head(record, options):
    """The lines that open taoreg.log."""
    v = record["versions"]
    lines = [f"taoreg {v['taoreg']} (petsc4py {v['petsc4py']}, PETSc {v['PETSc']}, Python {v['Python']}), "
             f"{record['ranks']} rank(s), {record['time']}",
             f"command line: {shlex.join(record['command_line'])}", f"working folder: {record['working_folder']}",
             f"options in effect ({OPTIONS_USED} repeats them):"]
    lines += [f"  {name}{'' if value is None else ' ' + value}  ({where})" for name, value, where, _ in options]
    lines.append("inputs (SHA-256):")
    lines += [f"  {role}: {r['path']} {r['sha256']}" for role, r in record["inputs"].items()]
    return "".join(f"# {printable(line, None)}\n" for line in lines)


def run_provenance(comm, opts, inputs, listed=()):
    """Collective: the run's Provenance (rank 0's is written; None on the other ranks).
    inputs: checkpoint.input_record's {role: {path, sha256}} (rank 0); listed: the files of
    the output folder written before the results that summary.json lists (checkpoint.h5)."""
    options = options_in_effect(comm, opts)
    if comm.rank != 0:
        return None
    argv = list(getattr(sys, "orig_argv", None) or [sys.executable, *sys.argv])
    when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    record = {"versions": versions(), "command_line": argv, "working_folder": os.getcwd(), "ranks": comm.size,
              "time": when,
              "options": {n: {"value": v, "source": w} for n, v, w, _ in options if n.startswith("-" + opts.prefix)},
              "petsc_options": {n: {"value": v, "source": w} for n, v, w, _ in options
                                if not n.startswith("-" + opts.prefix)},
              "inputs": inputs or {}, "options_file": OPTIONS_USED}
    return output.Provenance(record, log_head(record, options), {OPTIONS_USED: options_file(options, argv, when)},
                             tuple(listed))
