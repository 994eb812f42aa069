"""The examples/ scripts run as a user runs them (a child process from the checkout), and say
what their docstrings promise."""
import os
import re
import subprocess
import sys

from tests.helpers.cli import ROOT

EXAMPLES = os.path.join(ROOT, "examples")


def run_example(name, out):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, os.path.join(EXAMPLES, name), str(out)], capture_output=True, text=True,
                          cwd=out, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def numbers(line):
    return [float(x) for x in re.findall(r"-?\d+\.\d+", line)]


def test_every_example_has_a_test():
    scripts = sorted(f for f in os.listdir(EXAMPLES) if f.endswith(".py"))
    assert scripts == ["forward_simulation.py", "label_registration.py", "mesh_registration.py"]


def test_forward_simulation(tmp_path):
    lines = run_example("forward_simulation.py", tmp_path).splitlines()
    soft, stiff = (numbers(line)[-1] for line in lines[-2:])
    assert 0 < stiff < soft  # the stiffer ball moves less under the same force
    import meshio

    u = meshio.read(tmp_path / "forward_example.xdmf").point_data["u"]
    assert abs(abs(u).max() - soft) < 0.5 * soft  # the file holds the soft case's field


def test_mesh_registration(tmp_path):
    line = run_example("mesh_registration.py", tmp_path).splitlines()[-1]
    before, after = numbers(line)[:2]
    assert before > 0.5 and after < 0.2 * before  # the ball lands on the egg


def test_label_registration(tmp_path):
    lines = run_example("label_registration.py", tmp_path).splitlines()[-2:]
    for line in lines:
        dice_before, dice_after = numbers(line)[:2]
        assert dice_after > dice_before + 0.05, line
    assert (tmp_path / "label_registration" / "displacement.nii.gz").is_file()
    assert (tmp_path / "label_registration" / "summary.json").is_file()
