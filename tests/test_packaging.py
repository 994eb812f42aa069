"""The package as a user installs it: a wheel with the license, the console command, the
complete requirements and the options files, which the README's commands find from any
folder."""
import email
import os
import subprocess
import sys
import sysconfig
import zipfile

import pytest

import taoreg
from tests.helpers.cli import ROOT


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(out), ROOT], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    (path,) = out.glob("taoreg-*.whl")
    return path


def test_the_wheel_holds_what_a_user_needs(wheel):
    z = zipfile.ZipFile(wheel)
    names = z.namelist()
    info = f"taoreg-{taoreg.__version__}.dist-info"
    meta = email.message_from_bytes(z.read(f"{info}/METADATA"))
    assert meta["Version"] == taoreg.__version__  # one source of the version
    assert meta["License"] == "BSD-3-Clause" and f"{info}/LICENSE" in names
    required = {r.split()[0].split(";")[0].lower() for r in meta.get_all("Requires-Dist") if "extra ==" not in r}
    assert {"numpy", "scipy", "petsc4py", "mpi4py", "meshio", "simpleitk", "pygalmesh", "gmsh", "scikit-image",
            "matplotlib"} <= required
    assert "taoreg = taoreg.__main__:_main" in z.read(f"{info}/entry_points.txt").decode()
    shipped = sorted(os.path.basename(n) for n in names if "/data/share/taoreg/options/" in n)
    assert shipped == sorted(os.listdir(os.path.join(ROOT, "options")))


def test_the_installed_package_runs_the_readme_commands_from_any_folder(wheel, tmp_path):
    """Installed from the wheel into a fresh environment (the dependencies taken from this
    one), `taoreg -version` and `-options_file options/phantom.opts` work in an empty folder."""
    env_dir = tmp_path / "env"
    subprocess.run([sys._base_executable, "-m", "venv", "--system-site-packages", "--without-pip", str(env_dir)],
                   check=True, timeout=120)
    python = env_dir / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # this environment's packages after the new one's own (not its editable taoreg: a path
    # line in a .pth file adds the folder, it does not run the .pth files in it)
    with open(os.path.join(site, "dev-deps.pth"), "w") as fh:
        fh.write(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
                        "--no-index", str(wheel)], capture_output=True, text=True, timeout=120)
    if "no such option: --python" in r.stderr:  # pip < 22.3
        r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--prefix",
                            str(env_dir), str(wheel)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, PETSC_DIR=os.environ.get("PETSC_DIR", "/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real"))
    env.pop("PYTHONPATH", None)
    v = subprocess.run([str(env_dir / "bin" / "taoreg"), "-version"], cwd=work, env=env, capture_output=True,
                       text=True, timeout=60)
    assert v.returncode == 0 and v.stdout.startswith(f"taoreg {taoreg.__version__} "), v.stderr
    where = subprocess.run([str(python), "-c", "import taoreg; print(taoreg.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(env_dir))  # the installed copy, not the checkout
    r = subprocess.run([str(python), "-m", "taoreg.phantom", "-options_file", "options/phantom.opts",
                        "-phantom_scale", "0.6", "-phantom_landmarks", "1", "-phantom_truth_mesh_size", "4",
                        "-phantom_output", "ph"], cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (work / "ph" / "moving_labels.nii.gz").exists()
