"""Application options: typed tables of options read from the PETSc options database.

An option table lists, for each option under a prefix (``-taoreg_``, ``-phantom_``, ...),
its type, its default, a one-line help and the section -help shows it in.  An option that
sets a field of a settings dataclass (or a parameter of a function) takes its default from
there, so that the command line and the library cannot drift apart: the settings are the
one source of defaults, the table adds the command line's words.

Values are parsed here, so every malformed value gives the same kind of one-line message
naming the option.  An option that is not in the table, or that was given but never read by
the run, is an error: a misspelled option must not be silently ignored.
"""
import difflib
import inspect
import math
from dataclasses import MISSING, dataclass, fields, is_dataclass

from petsc4py import PETSc

from ..errors import PARAMETER, printable  # noqa: F401 - printable: the app's name for it
from ..errors import InputError as _InputError


def InputError(message):  # noqa: N802 - every rank parses the same options: collective
    return _InputError(message, collective=True)


@dataclass(frozen=True)
class Option:
    name: str  # without the prefix
    kind: str  # one of PARSERS
    default: object
    help: str
    section: str
    choices: tuple = ()
    default_text: str = None  # how -help shows a default that is not a plain value
    sets: tuple = None  # (settings dataclass or function, field or parameter name) the option sets


def default_of(source, name):
    """The default of field `name` of a dataclass, or of parameter `name` of a function."""
    if is_dataclass(source):
        f = {f.name: f for f in fields(source)}[name]
        return f.default_factory() if f.default_factory is not MISSING else f.default
    return inspect.signature(source).parameters[name].default


class Table(dict):
    """An option table: {name: Option} in the order -help shows them, with the lines -help
    prints above them."""

    def __init__(self, intro=()):
        super().__init__()
        self.intro = list(intro)

    def add(self, section, name, kind, help, default=None, choices=(), default_text=None, sets=None):
        """Add an option; with sets=(source, field) its default is the source's (default_of)."""
        if sets is not None:
            default = default_of(*sets)
        self[name] = Option(name, kind, default, help, section, tuple(choices), default_text, sets)


# ---------------------------------------------------------------- parsing of values
def _finite(name, text):
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"option -{name}: '{printable(text)}' is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"option -{name}: '{text}' is not a finite number")
    return v


def _int(name, text):
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"option -{name}: '{printable(text)}' is not an integer") from None
    if abs(value) >= 2**31:  # PETSc's integers are 32-bit
        raise InputError(f"option -{name}: {text} is too large")
    return value


def _bool(name, text):
    t = text.strip().lower()
    if t in ("", "1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise InputError(f"option -{name}: '{printable(text)}' is not true or false")


def _items(text):
    return [t.strip() for t in text.split(",") if t.strip()]


def _labels(name, text):
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(_int(name, t) for t in _items(text))


def _labelmap(name, text):
    """'10,3:30' -> {None: 10.0, 3: 30.0}; None is the value for every other label."""
    out = {}
    for item in _items(text):
        if ":" in item:
            k, v = item.split(":", 1)
            out[_int(name, k.strip())] = _finite(name, v.strip())
        else:
            if None in out:
                raise InputError(f"option -{name}: two default values in '{text}'")
            out[None] = _finite(name, item)
    return out


def _namemap(name, text):
    out = {}
    for item in _items(text):
        if ":" not in item:
            raise InputError(f"option -{name}: '{item}' is not LABEL:NAME")
        k, v = item.split(":", 1)
        out[_int(name, k.strip())] = v.strip()
    return out


def _reals(name, text):
    return tuple(_finite(name, t) for t in _items(text))


PARSERS = {
    "bool": _bool,
    "int": _int,
    "real": _finite,
    "string": lambda name, text: text,
    "path": lambda name, text: text,
    "choice": None,  # checked against Option.choices
    "labels": _labels,
    "labelmap": _labelmap,
    "namemap": _namemap,
    "reals": _reals,
    "strings": lambda name, text: tuple(_items(text)),
}


def _format_default(opt):
    if opt.default_text:
        return opt.default_text
    d = opt.default
    if d is None:
        return "(none)"
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, dict):
        if not d:
            return "(none)"
        return ",".join(f"{v:g}" if k is None else f"{k}:{v:g}" if isinstance(v, float) else f"{k}:{v}"
                        for k, v in d.items())
    if isinstance(d, tuple):
        return ",".join(str(x) for x in d) if d else "(none)"
    return str(d)


class AppOptions:
    """Typed access to one table of options under one prefix; remembers what the run read."""

    def __init__(self, table, prefix, db=None, mode_option="mode"):
        self.db = db if db is not None else PETSc.Options()
        self.table = table
        self.prefix = prefix
        self.mode_option = mode_option
        self.read = set()
        # a settings field or function parameter -> the option that sets it
        self.option_of = {o.sets[1]: o.name for o in table.values() if o.sets is not None}

    def settings(self, cls):
        """An instance of the settings dataclass cls with every field that an option sets read
        from it (nested settings dataclasses likewise); the other fields keep their defaults."""
        values = {}
        for f in fields(cls):
            if isinstance(f.type, type) and is_dataclass(f.type):
                values[f.name] = self.settings(f.type)
        for opt in self.table.values():
            if opt.sets is not None and opt.sets[0] is cls:
                values[opt.sets[1]] = self[opt.name]
        return cls(**values)

    def render(self, text):
        """A message for the user: the parameter names marked in it (see taoreg.errors)
        become the options that set them, "`rms_tol`" -> "-taoreg_rms_tol"."""
        def option(match):
            name = match.group(1)
            name = self.option_of.get(name, name)
            return f"-{self.prefix}{name}" if name in self.table else match.group(1)

        return PARAMETER.sub(option, str(text))

    def given(self, name):
        """True when the user gave the option (on the command line or in an options file)."""
        self._spec(name)
        return self.db.hasName(self.prefix + name)

    def __getitem__(self, name):
        opt = self._spec(name)
        self.read.add(name)
        key = self.prefix + name
        if not self.db.hasName(key):
            return opt.default
        text = self.db.getString(key, "")
        text = "" if text is None else str(text)
        if opt.kind == "choice":
            if text not in opt.choices:
                raise InputError(f"option -{key}: '{printable(text)}' is not one of {', '.join(opt.choices)}")
            return text
        if opt.kind in ("path", "string", "int", "real", "labelmap", "namemap", "reals") and text == "":
            raise InputError(f"option -{key} needs a value")
        return PARSERS[opt.kind](key, text)

    def _spec(self, name):
        try:
            return self.table[name]
        except KeyError:
            raise KeyError(f"taoreg bug: option {name} is not in the table") from None

    def given_names(self):
        try:
            names = self.db.getAll()
        except UnicodeDecodeError:  # e.g. from PETSC_OPTIONS
            raise InputError("an option is not valid UTF-8 text") from None
        return sorted(k[len(self.prefix):] for k in names if k.startswith(self.prefix))

    def check_known(self):
        """Refuse options under our prefix that are not in the table, suggesting the closest name."""
        for name in self.given_names():
            if name not in self.table:
                close = difflib.get_close_matches(name, self.table, n=1)
                hint = f" (did you mean -{self.prefix}{close[0]}?)" if close else ""
                raise InputError(f"unknown option -{self.prefix}{printable(name)}{hint}; -help lists the options")

    def check_used(self):
        """Refuse options that were given but that this run never read (they would do nothing).

        Collective: an option counts as read when any rank read it (rank 0 alone reads the
        input options), so that every rank comes to the same verdict."""
        read = set().union(*PETSc.COMM_WORLD.tompi4py().allgather(set(self.read)))
        for name in self.given_names():
            if name in self.table and name not in read:
                where = ""
                if self.mode_option in self.table:
                    mode = self.db.getString(self.prefix + self.mode_option, self.table[self.mode_option].default)
                    where = f" (-{self.prefix}{self.mode_option} {mode})"
                raise InputError(f"option -{self.prefix}{name} was given but is not used by this run"
                                 f"{where}; remove it")


def help_table(table, prefix):
    """An option table, grouped by section, as printed by -help."""
    lines = list(table.intro) + [""]
    width = max(len(o.name) for o in table.values()) + len(prefix) + 2
    section = None
    for opt in table.values():
        if opt.section != section:
            section = opt.section
            lines.append(f"  [{section}]")
        kind = "|".join(opt.choices) if opt.kind == "choice" else opt.kind
        lines.append(f"  -{prefix + opt.name:<{width}} <{kind}> default {_format_default(opt)}")
        lines.append(f"  {'':<{width + 1}} {opt.help}")
    return "\n".join(lines)
