"""The comparison's command line (taoreg.compare.cli) on one tiny case, and a refused method."""


def test_command_line(tmp_path, taoreg_cli):
    r = taoreg_cli(["-compare_output", str(tmp_path), "-compare_seeds", "4", "-compare_scale", "0.5",
                    "-compare_truth_mesh_size", "5", "-compare_spacing", "1.5,1.5,2", "-compare_methods", "identity",
                    "-compare_landmarks", "2", "-compare_variants", "clean,boundary"], module="taoreg.compare")
    assert r.returncode == 0, r.stderr
    assert "| 4 | 1 |" in r.stdout and "### boundary" in r.stdout and "### clean" in r.stdout
    r = taoreg_cli(["-compare_methods", "elastix"], module="taoreg.compare")
    assert r.returncode == 2 and "unknown method" in r.stderr
