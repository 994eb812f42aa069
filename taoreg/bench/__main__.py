"""python -m taoreg.bench [forward] [gradient] [registration] [dataterms] [-bench_* options]

Each benchmark prints markdown tables; all of them go to -bench_output (default
out/bench/bench.md) and each one also to NAME.md beside it, with the command that made it:
`-bench_output docs/benchmarks/bench.md` regenerates the tables in docs/.
"""
import datetime
import os
import subprocess
import sys

TITLES = {"forward": "the forward model", "gradient": "the gradient",
          "registration": "registration of the demo phantom", "dataterms": "the image and landmark-pair terms"}


HELP = ("-help", "--help", "-h")


def usage():
    """The benchmarks, their options and defaults (for -help)."""
    import importlib

    lines = [__doc__.strip().splitlines()[0], "",
             "  -bench_output PATH   where the tables go (default out/bench/bench.md; each NAME.md beside it)", ""]
    for name, title in TITLES.items():
        mod = importlib.import_module(f"{__package__}.{name}")
        lines.append(f"{name}: {title}{'' if name != 'dataterms' else ' (run only when named)'}")
        for opt, default, text in mod.OPTIONS:
            lines.append(f"  -bench_{opt} {default or '(none)'}   {text}")
        lines.append("")
    return "\n".join(lines)


def main():
    args = sys.argv[1:]
    if any(a in HELP for a in args):
        print(usage())
        return 0
    import petsc4py

    k = next((i for i, a in enumerate(args) if a.startswith("-")), len(args))
    names, argv = args[:k], [sys.argv[0]] + args[k:]  # benchmark names come before the options
    petsc4py.init(argv)
    from petsc4py import PETSc

    from . import dataterms, forward, gradient, registration
    from .common import machine

    suites = {"forward": forward.main, "gradient": gradient.main, "registration": registration.main,
              "dataterms": dataterms.main}
    names = names or [n for n in suites if n != "dataterms"]  # dataterms by name: it makes a phantom case
    opts = PETSc.Options("bench_")
    out = opts.getString("output", "out/bench/bench.md")
    unknown = [n for n in names if n not in suites]
    if unknown:
        print(f"taoreg.bench: unknown benchmark {', '.join(unknown)}; choose from {', '.join(suites)}",
              file=sys.stderr)
        return 2
    text = [f"Machine: {machine()}", ""]
    folder = os.path.dirname(out) or "."
    os.makedirs(folder, exist_ok=True)
    for name in names:
        tables = suites[name](opts)
        text += [tables, ""]
        write(os.path.join(folder, f"{name}.md"), provenance(name, args[k:]) + tables + "\n")
    report = "\n".join(text)
    print(report)
    write(out, report)
    print(f"wrote {out} and {', '.join(n + '.md' for n in names)} beside it")
    return 0


def provenance(name, options):
    """The heading of a benchmark's file: what it is, and the command, version and machine that made it."""
    from ..version import __version__
    from .common import machine

    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=os.path.dirname(__file__)).stdout.strip()
    except OSError:
        rev = ""
    command = " ".join(["python -m taoreg.bench", name, *options])
    return (f"# Benchmark: {TITLES[name]}\n\n"
            f"Made by `{command}` on {datetime.date.today().isoformat()} with taoreg {__version__}"
            f"{f' ({rev})' if rev else ''}; machine: {machine()}.  Timings on shared machines drift by "
            f"tens of percent between hours: compare rows of one run.\n\n")


def write(path, text):
    with open(path + ".tmp", "w") as fh:
        fh.write(text)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    sys.exit(main())
