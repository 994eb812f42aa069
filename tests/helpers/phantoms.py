"""The small phantom of the label-image tests (scale 0.7, 1 x 1 x 2 mm voxels, 3 landmarks),
and the command line that registers it."""
from tests.helpers.cli import run_taoreg


def run_phantom(args, cwd=None):
    return run_taoreg(args, cwd=cwd, module="taoreg.phantom")


def make_small_phantom(folder):
    r = run_phantom(["-phantom_output", str(folder), "-phantom_scale", "0.7", "-phantom_truth_mesh_size", "2.5",
                     "-phantom_spacing", "1,1,2", "-phantom_landmarks", "3"])
    assert r.returncode == 0, r.stderr


def base(phantom, out):
    """The command line of a registration of the phantom into `out`."""
    p = lambda name: str(phantom / name)  # noqa: E731
    return ["-taoreg_moving_labels", p("moving_labels.nii.gz"), "-taoreg_reference_labels",
            p("reference_labels.nii.gz"), "-taoreg_fixed_labels", "5", "-taoreg_output", str(out),
            "-taoreg_label_names", "1:tissue,2:prostate,3:bladder,4:rectum,5:bone",
            # the loads on the organs that push the prostate, a uniform pressure per wall (quick)
            "-taoreg_force_labels", "3,4", "-taoreg_pressure_modes", "1"]
