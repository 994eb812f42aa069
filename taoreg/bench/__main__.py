"""python -m taoreg.bench [forward] [-bench_sizes 10000,100000,1000000] [-bench_ranks 1,2]"""
import sys


def main():
    import petsc4py

    args = sys.argv[1:]
    k = next((i for i, a in enumerate(args) if a.startswith("-")), len(args))
    names, argv = args[:k], [sys.argv[0]] + args[k:]  # benchmark names come before the options
    petsc4py.init(argv)
    from petsc4py import PETSc

    from . import forward, gradient, machine, registration

    suites = {"forward": forward.main, "gradient": gradient.main, "registration": registration.main}
    names = names or list(suites)
    opts = PETSc.Options("bench_")
    out = opts.getString("output", "out/bench/bench.md")
    unknown = [n for n in names if n not in suites]
    if unknown:
        print(f"taoreg.bench: unknown benchmark {', '.join(unknown)}; choose from {', '.join(suites)}",
              file=sys.stderr)
        return 2
    text = [f"Machine: {machine()}", ""]
    for name in names:
        text.append(suites[name](opts))
        text.append("")
    report = "\n".join(text)
    print(report)
    import os

    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out + ".tmp", "w") as fh:
        fh.write(report)
    os.replace(out + ".tmp", out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
