"""The command line as a user meets it: options, errors, output, and 1 rank against 2."""
import json
import os

import h5py
import meshio
import numpy as np
import pytest

from tests.helpers.cli import ROOT

MESH = os.path.join(ROOT, "meshes", "box_inclusion.msh")
BASE = ["-taoreg_mode", "forward", "-taoreg_moving_mesh", MESH, "-taoreg_fix_outer_boundary",
        "-taoreg_E0", "10,2:30", "-taoreg_pressure", "2:2.0"]


def displacement(folder):
    m = meshio.read(os.path.join(folder, "forward.xdmf"))
    return m.point_data["displacement"]


def test_forward_run_writes_paraview_output(tmp_path, taoreg_cli):
    out = tmp_path / "run"
    r = taoreg_cli(BASE + ["-taoreg_output", str(out)])
    assert r.returncode == 0, r.stderr
    assert "max |u|" in r.stdout and "WARNING" not in r.stderr
    assert sorted(os.listdir(out)) == ["forward.h5", "forward.xdmf", "options_used.opts", "summary.json", "taoreg.log"]
    # the log: what was run (the provenance, lines "# ..."), then the console up to the writing of the results
    head, console = (out / "taoreg.log").read_text().split("# console:\n")
    assert head.startswith("# taoreg ") and f"-taoreg_output {out}  (command line)" in head
    assert console and r.stdout.startswith(console)
    U = displacement(out)
    m = meshio.read(os.path.join(out, "forward.xdmf"))
    assert U.shape == (1280, 3) and np.abs(U).max() > 1e-3
    assert set(m.cell_data) >= {"region", "E"}
    s = json.loads((out / "summary.json").read_text())
    assert s["E"] == {"1": 10.0, "2": 30.0} and s["ranks"] == 1
    with h5py.File(out / "forward.h5") as h5:
        assert len(h5.keys()) >= 3


def test_one_and_two_ranks_agree(tmp_path, taoreg_cli):
    r1 = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path / "one")])
    r2 = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path / "two")], ranks=2)
    assert r1.returncode == 0 and r2.returncode == 0, r2.stderr
    u1, u2 = displacement(tmp_path / "one"), displacement(tmp_path / "two")
    assert np.abs(u1 - u2).max() < 1e-8 * np.abs(u1).max()
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["ranks"] == 2


def test_options_file_and_petsc_solver_options(tmp_path, taoreg_cli):
    opts = tmp_path / "run.opts"
    opts.write_text("\n".join(BASE[i] + " " + BASE[i + 1] if i + 1 < len(BASE) and not
                              BASE[i + 1].startswith("-") else BASE[i]
                              for i in range(len(BASE)) if BASE[i].startswith("-")))
    r = taoreg_cli(["-options_file", str(opts), "-options_file", os.path.join(ROOT, "options", "direct.opts"),
                    "-taoreg_output", str(tmp_path / "d"), "-elast_ksp_view"])
    assert r.returncode == 0, r.stderr
    assert "type: mumps" in r.stdout or "MUMPS" in r.stdout
    r2 = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path / "g"), "-options_file",
                            os.path.join(ROOT, "options", "gamg.opts"), "-elast_ksp_view"])
    assert r2.returncode == 0 and "type: gamg" in r2.stdout
    assert np.abs(displacement(tmp_path / "d") - displacement(tmp_path / "g")).max() < 1e-8


@pytest.mark.parametrize("extra, message", [
    (["-taoreg_presure", "2:1"], "unknown option -taoreg_presure (did you mean -taoreg_pressure?)"),
    (["-taoreg_tissue"], "unknown option -taoreg_tissue"),
    (["-taoreg_E0", "10,2:abc"], "option -taoreg_E0: 'abc' is not a number"),
    (["-taoreg_E0", "10,2:-1"], "-taoreg_E0: -1 for label 2 is out of range"),
    (["-taoreg_poisson", "0.5"], "-taoreg_poisson: 0.5 (the default) is out of range (-1 < value < 0.5)"),
    (["-taoreg_partition", "metis"], "option -taoreg_partition: 'metis' is not one of petsc, rcb"),
    # a label that is no region of the mesh: its value would be ignored
    (["-taoreg_fixed_labels", "7"], "-taoreg_fixed_labels: label 7 is not a region of the mesh"),
    (["-taoreg_E0", "10,9:30"], f"-taoreg_E0: label 9 is not a region of the mesh {MESH} (regions: 1, 2)"),
    # PETSc's own options: its reason, without its call stack
    (["-elast_ksp_type", "bogus"], "PETSc refused an option: Unable to find requested KSP type bogus"),
    (["-elast_pc_type", "bogus"], "PETSc refused an option: Unable to find requested PC type bogus"),
    # a value PETSc cannot parse, also where this run (a direct solve) would never read it
    (["-elast_ksp_rtol", "abc"], "PETSc refused an option: Input string abc has no numeric value (-elast_ksp_rtol abc)"),
    (["-elast_ksp_norm_type", "bogus"], "Unknown option bogus for -elast_ksp_norm_type"),
    # control characters in a value are shown escaped, not sent to the terminal
    (["-elast_ksp_type", "bo\x1b[31mgus"], "Unable to find requested KSP type bo\\x1b[31mgus"),
    (["-taoreg_moving_mesh", "/tmp/a\x07b.msh"], "mesh file /tmp/a\\x07b.msh does not exist"),
])
def test_bad_options_are_one_clear_line(tmp_path, taoreg_cli, extra, message):
    r = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path)] + extra)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "summary.json").exists()


def test_petsc_option_values_are_checked_before_any_work(tmp_path, taoreg_cli):
    # before the mesh is read: its absence is not what the run says
    r = taoreg_cli(["-taoreg_mode", "forward", "-taoreg_moving_mesh", str(tmp_path / "no.msh"), "-taoreg_pressure", "2:1",
                    "-taoreg_output", str(tmp_path / "out"), "-tao_max_it", "1.5"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == ("taoreg: error: PETSc refused an option: Input string 1.5 has no integer value (do not "
                                "include . in it) (-tao_max_it 1.5)")


@pytest.mark.parametrize("extra, message", [
    (["-taoreg_E0", "-1"], "-taoreg_E0: -1 (the default) is out of range (0 < value)"),
    (["-taoreg_poisson", "0.7"], "-taoreg_poisson: 0.7 (the default) is out of range (-1 < value < 0.5)"),
    (["-taoreg_E_min", "20"], "-taoreg_E0 10 (the default) is outside its bounds [-taoreg_E_min 20, -taoreg_E_max 10000]"),
    (["-taoreg_rms_tol", "-1"], "-taoreg_rms_tol must be a non-negative number (got -1.0)"),
])
def test_settings_are_refused_before_any_file_is_read(tmp_path, taoreg_cli, extra, message):
    # the label images do not exist: the settings are refused first, before reading or meshing
    r = taoreg_cli(["-taoreg_moving_labels", str(tmp_path / "m.nii.gz"), "-taoreg_reference_labels",
                    str(tmp_path / "r.nii.gz"), "-taoreg_output", str(tmp_path / "out")] + extra, timeout=60)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.strip() == f"taoreg: error: {message}", r.stderr


def test_no_fixed_node_refused(tmp_path, taoreg_cli):
    args = [a for a in BASE if a != "-taoreg_fix_outer_boundary"] + ["-taoreg_output", str(tmp_path)]
    r = taoreg_cli(args)
    assert r.returncode == 2
    assert "no fixed node" in r.stderr and "singular" in r.stderr


def test_missing_mesh(tmp_path, taoreg_cli):
    r = taoreg_cli(["-taoreg_mode", "forward", "-taoreg_moving_mesh", str(tmp_path / "no.msh"),
                    "-taoreg_pressure", "2:1"])
    assert r.returncode == 2 and "no.msh does not exist" in r.stderr


def test_diverged_solve_names_reason_and_options(tmp_path, taoreg_cli):
    r = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path), "-elast_ksp_type", "cg", "-elast_pc_type", "gamg",
                           "-elast_ksp_max_it", "2"])
    assert r.returncode == 3
    assert "DIVERGED_MAX_IT" in r.stderr and "-elast_ksp_type" in r.stderr
    assert not (tmp_path / "forward.xdmf").exists()


def test_help_lists_taoreg_options_by_job_then_says_where_petscs_are(taoreg_cli):
    r = taoreg_cli(["-help"])
    assert r.returncode == 0
    out = r.stdout
    assert "-taoreg_E0" in out and "default 10" in out and "  [meshing]" in out and "  [apply]" in out
    # PETSc's ~600 lines are one command away, not here; the options every program takes are named
    assert "-elast_pc_type <" not in out and "PCSetType" not in out and len(out.splitlines()) < 250
    assert "python -m taoreg -help petsc" in out
    assert all(f"\n  {flag} " in out for flag in ("-options_file", "-version", "-help"))
    r = taoreg_cli(["-help", "petsc"])
    assert r.returncode == 0 and "-taoreg_mode" not in r.stdout
    assert "-elast_ksp_type" in r.stdout and "-part_mat_partitioning_type" in r.stdout and "-tao_" in r.stdout


def test_simulation_modules_do_not_load_simpleitk():
    # SimpleITK's libraries cost every process ~95 MB of resident memory (the forward
    # benchmark's GAMG rows): only the image modules may load it, when they are used
    import subprocess
    import sys

    code = ("import sys, petsc4py; petsc4py.init([]); "
            "import taoreg.fem.forward, taoreg.app.options, taoreg.app.table, taoreg.app.modes, "
            "taoreg.inverse.register, taoreg.app.run, taoreg.mesh.labels; "
            "print('SimpleITK' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_unusable_output_folder_is_refused_before_any_work(tmp_path, taoreg_cli):
    taken = tmp_path / "taken"
    taken.write_text("a file, not a folder")
    for out, message in ((taken, "is a file, not a folder"), (taken / "sub", "cannot make or write into it"),
                         ("/proc/taoreg-out", "cannot make or write into it")):
        r = taoreg_cli(BASE + ["-taoreg_output", str(out)])
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "-taoreg_output" in lines[0] and message in lines[0], r.stderr
    assert taken.read_text() == "a file, not a folder"


def test_debug_shows_the_traceback(tmp_path, taoreg_cli):
    r = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path), "-taoreg_E0", "10,2:-1", "-taoreg_debug"])
    assert r.returncode == 2
    assert "Traceback" in r.stderr and r.stderr.strip().splitlines()[-1].startswith("taoreg: error: -taoreg_E0")


def test_a_misspelt_petsc_option_is_said(tmp_path, taoreg_cli):
    r = taoreg_cli(BASE + ["-taoreg_output", str(tmp_path), "-elast_ksp_rtoll", "1e-8", "-log_view_memory_x", "1"])
    assert r.returncode == 0, r.stderr
    assert "WARNING: option -elast_ksp_rtoll was not used by this run" in r.stderr
    assert "log_view" not in r.stderr  # PETSc's own, read at its finalize


def test_version_console_command_and_a_positional_argument(tmp_path):
    import subprocess
    import sys

    taoreg = os.path.join(os.path.dirname(sys.executable), "taoreg")  # the console command pip made
    for cmd in ([taoreg, "-version"], [sys.executable, "-m", "taoreg", "--version"]):
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert r.returncode == 0 and r.stdout.startswith("taoreg 0.") and "petsc4py 3." in r.stdout, r.stderr
    r = subprocess.run([taoreg, "run.opts", "-taoreg_mode", "forward"], capture_output=True, text=True, cwd=ROOT,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == (
        "taoreg: error: unexpected argument 'run.opts': arguments are options (-name value); "
        "an options file is given as -options_file FILE")
