"""The benchmarks' command line: -help lists them and their options, and runs nothing."""
import subprocess
import sys

import pytest

from taoreg.bench import dataterms, forward, gradient, option, registration


@pytest.mark.parametrize("flag", ["-help", "--help"])
def test_help_lists_every_benchmark_and_option_and_exits(tmp_path, flag):
    r = subprocess.run([sys.executable, "-m", "taoreg.bench", "gradient", flag, "-bench_output",
                        str(tmp_path / "b.md")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for mod, name in ((forward, "forward"), (gradient, "gradient"), (registration, "registration"),
                      (dataterms, "dataterms")):
        assert f"\n{name}: " in r.stdout
        for opt, default, _ in mod.OPTIONS:
            assert f"-bench_{opt} {default or '(none)'}" in r.stdout
    assert "Machine:" not in r.stdout and not (tmp_path / "b.md").exists()  # nothing ran


def test_an_option_takes_its_default_from_the_table():
    from petsc4py import PETSc

    opts = PETSc.Options("bench_")
    assert option(opts, gradient.OPTIONS, "gradient_h") == "4"
    opts.setValue("gradient_h", "3.5,2")
    try:
        assert option(opts, gradient.OPTIONS, "gradient_h") == "3.5,2"
    finally:
        opts.delValue("gradient_h")
