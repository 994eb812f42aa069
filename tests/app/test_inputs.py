"""The command line's inputs and console (issue 29): a mesh elsewhere than its reference
surfaces refused with one line, what -taoreg_quiet may not hide, control characters escaped
on the console and in taoreg.log, and non-finite voxels and spacings of the images refused;
a DICOM series folder chosen by its UID (issue 32)."""
import os
import subprocess
import sys

import meshio
import numpy as np
import pytest

from tests.helpers.cli import env, run_taoreg
from tests.helpers.meshes import ball_surface, cube_with_organ


def write_case(folder, shift=0.0, scale=1.0):
    """A 12 mm cube with a cubic organ (label 2) as a .vtu, and a ball as the organ's reference
    surface (moved by shift mm along x, scaled by scale) as an .stl; the arguments of a short
    registration of one to the other (1-2 s)."""
    m = cube_with_organ()
    meshio.write(os.path.join(folder, "cube.vtu"), meshio.Mesh(m.points, [("tetra", m.tets)],
                                                                cell_data={"region": [m.regions]}))
    s = ball_surface((6.3, 5.8, 6.1), 2.9)
    v = s.vertices * scale + np.array([shift, 0.0, 0.0])
    meshio.write(os.path.join(folder, "ball.stl"), meshio.Mesh(v, [("triangle", s.triangles)]))
    return ["-taoreg_moving_mesh", os.path.join(folder, "cube.vtu"), "-taoreg_reference_surfaces",
            f"2:{os.path.join(folder, 'ball.stl')}", "-taoreg_fix_outer_boundary", "-taoreg_loads", "nodal",
            "-taoreg_distance_spacing", "0.5", "-taoreg_alternate_cycles", "3",
            "-taoreg_output", os.path.join(folder, "out")]


def one_error_line(r):
    """The message of a run refused with one line (exit status 2, nothing else on stderr)."""
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    lines = r.stderr.strip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith("taoreg: error: "), r.stderr
    return lines[0][len("taoreg: error: "):]


def test_a_reference_surface_elsewhere_than_its_organ_is_refused(tmp_path):
    """Mesh mode had no check of where the surfaces are (image mode checks that the images
    overlap): a surface 1000 mm away ran to its end on garbage with exit 4.  (In metres, or
    scaled by 1e30: tests/inverse/test_registration.py, through the library.)"""
    args = write_case(str(tmp_path), shift=1000.0)
    r = run_taoreg(args + ["-taoreg_label_names", "2:prostate"])
    assert one_error_line(r) == (f"reference surface 2:{tmp_path / 'ball.stl'} lies 995.4 mm from the mesh's region "
                                 f"2 (prostate) (boxes do not overlap): are both in mm, in the same frame?")
    assert not (tmp_path / "out").exists()


def run_with_fault(fault, args):
    """The command line with a failure injected into the elasticity solver (tests.helpers.faults)."""
    return subprocess.run([sys.executable, "-m", "tests.helpers.faults", fault, *args], env=env(),
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("quiet", [True, False], ids=["quiet", "not quiet"])
def test_why_a_run_failed_is_on_stderr_also_when_quiet(tmp_path, quiet):
    """-taoreg_quiet hides the progress lines only: why a run stopped early on a solver
    failure, and what to try, go to stderr always (with -taoreg_quiet they were not printed
    at all: exit status 3 without a word)."""
    r = run_with_fault("diverge:8", write_case(str(tmp_path)) + (["-taoreg_quiet"] if quiet else []))
    assert r.returncode == 3, r.stderr[-2000:]
    err = r.stderr.splitlines()
    assert [l.split(":")[1].strip() for l in err] == ["stopped early, keeping the best parameters so far (objective "
                                                      "2.2973)", "stopped", "the elasticity solver failed"], err
    assert "DIVERGED_INJECTED" in err[0] and "options/direct.opts" in err[2]
    if quiet:
        assert r.stdout == ""
    else:  # the progress lines, and none of what went to stderr
        assert " it " in r.stdout and "taoreg: wrote" in r.stdout and "stopped" not in r.stdout


def test_warnings_and_why_a_result_is_not_valid_are_on_stderr_also_when_quiet(tmp_path):
    """A ball that the cube's organ can only reach by folding the tissue (fixed outer
    boundary): the WARNING line and the stop reason that says why the result is not valid
    are printed with -taoreg_quiet, on stderr.  A run that ends as it was told to (at its
    last cycle) prints nothing with -taoreg_quiet."""
    args = write_case(str(tmp_path))
    s = ball_surface((6.0, 6.0, 6.0), 5.5)
    meshio.write(tmp_path / "ball.stl", meshio.Mesh(s.vertices, [("triangle", s.triangles)]))
    r = run_taoreg(args + ["-taoreg_quiet"])
    assert r.returncode == 4 and r.stdout == "", (r.stdout, r.stderr)
    err = r.stderr.splitlines()
    assert len(err) == 2 and err[0].startswith("taoreg: stopped: ") and "not physically valid" in err[0], err
    assert err[1].startswith("taoreg: WARNING: ") and "elements of the map are inverted" in err[1]
    r = run_taoreg(write_case(str(tmp_path)) + ["-taoreg_alternate_cycles", "1", "-taoreg_quiet"])
    assert r.returncode == 0 and r.stdout == "" and r.stderr == "", (r.stdout, r.stderr)


def test_control_characters_are_shown_escaped_on_the_console_and_in_the_log(tmp_path):
    """An ESC (which a terminal obeys) or a newline (which makes a line of its own) in a label
    name or a path is printed escaped: in the library's lines (progress, and warnings on
    stderr), in the lines printed directly (the mesh's notes) and in taoreg.log; the log
    keeps one line per line."""
    args = write_case(str(tmp_path))
    # a mesh file whose name holds an ESC, with reversed tetrahedra: reading it says so (a note)
    m = cube_with_organ()
    tets = m.tets.copy()
    tets[:3] = tets[:3, [1, 0, 2, 3]]
    odd = str(tmp_path / "cu\x1bbe.vtu")
    meshio.write(odd, meshio.Mesh(m.points, [("tetra", tets)], cell_data={"region": [m.regions]}))
    args[args.index("-taoreg_moving_mesh") + 1] = odd
    r = run_taoreg(args + ["-taoreg_label_names", "2:pro\x1bst\na\rte"])
    assert r.returncode == 0, r.stderr[-2000:]
    log = (tmp_path / "out" / "taoreg.log").read_text()
    for text in (r.stdout, r.stderr, log):
        assert "\x1b" not in text and "\r" not in text
    assert "cu\\x1bbe.vtu: reoriented 3" in r.stdout, r.stdout
    lines = [l for l in r.stdout.splitlines() if l.startswith("taoreg:")]
    assert len(lines) == len(r.stdout.splitlines())  # no line cut in two by a name
    assert sum("pro\\x1bst\\na\\rte" in l for l in lines) > 5
    # after its head (the provenance, the label names escaped there too), all but the last line of the
    # console, which says it was written
    head, console = log.split("# console:\n")
    assert "#   -taoreg_label_names 2:pro\\x1bst\\na\\rte  (command line)\n" in head
    assert console.splitlines() == r.stdout.splitlines()[:-1]


def image_case(folder):
    """Tiny label images (tests.app.test_fuzz.label_arrays) as files, and the arguments of an
    image-mode run on them."""
    from tests.app.test_fuzz import label_arrays, write_image

    mov, ref = label_arrays()
    return ["-taoreg_moving_labels", write_image(os.path.join(folder, "moving.nii.gz"), mov),
            "-taoreg_reference_labels", write_image(os.path.join(folder, "reference.nii.gz"), ref),
            "-taoreg_fixed_labels", "5", "-taoreg_report", "0", "-taoreg_output", os.path.join(folder, "out")]


def test_the_intensity_images_are_named_by_their_files(tmp_path):
    """The image term's checks of the intensity images said "moving image must be a scalar
    image" without saying which file; a single slice is refused as it is read (issue 32)."""
    import SimpleITK as sitk

    from tests.app.test_fuzz import label_arrays, write_image

    mov, ref = label_arrays()
    scalar = write_image(tmp_path / "scalar.nii.gz", ref.astype(np.float32))
    img = sitk.ReadImage(scalar)
    sitk.WriteImage(sitk.Compose(img, img, img), str(tmp_path / "rgb.mha"))
    thin = write_image(tmp_path / "thin.nii.gz", ref[:1].astype(np.float32))
    for moving, reference, says in (
            (tmp_path / "rgb.mha", scalar, f"moving image {tmp_path / 'rgb.mha'} must be a scalar image, got 3 "
                                           f"components per pixel"),
            (scalar, thin, f"reference image {thin} is a single slice (30 x 30 x 1 voxels, one along z): a 3-D "
                           f"registration needs a volume of at least 2 voxels along every axis")):
        r = run_taoreg(image_case(str(tmp_path)) + ["-taoreg_moving_image", str(moving),
                                                    "-taoreg_reference_image", str(reference)])
        assert one_error_line(r) == says


def test_non_finite_voxels_and_spacings_end_the_run_with_one_line(tmp_path):
    """What ITK's NIfTI reader silently changes (inf and NaN voxels into 0, a pixdim of 0 into
    1 mm) ends the run before any work, with one line naming the file."""
    import gzip
    import struct

    import SimpleITK as sitk

    from tests.app.test_fuzz import label_arrays, write_image

    mov, ref = label_arrays()
    f = ref.astype(np.float32)
    f[7, 12, 10] = np.inf
    inf = write_image(tmp_path / "inf.nii.gz", f)
    zero = tmp_path / "zero.nii.gz"
    raw = bytearray(gzip.decompress(open(write_image(zero, ref), "rb").read()))
    raw[84:88] = struct.pack("<f", 0.0)  # pixdim[2]
    zero.write_bytes(gzip.compress(bytes(raw)))
    intensities = sitk.GetArrayFromImage(sitk.ReadImage(write_image(tmp_path / "i.nii.gz", mov.astype(np.float32))))
    intensities[3, 4, 5] = np.nan
    nan = write_image(tmp_path / "nan.nii.gz", intensities)
    base = image_case(str(tmp_path))
    for option, path, says in (
            ("-taoreg_reference_labels", inf, f"reference labels image {inf} holds non-integer values (e.g. inf at "
                                              f"voxel x=10, y=12, z=7); labels must be integers"),
            ("-taoreg_moving_labels", str(zero), f"cannot read moving labels image {zero}: the voxel spacing in its "
                                                 f"header (pixdim[1..3] 1 0 2) must be finite and positive"),
            ("-taoreg_moving_image", nan, f"moving image {nan} holds a value that is not finite (nan at voxel x=5, "
                                          f"y=4, z=3); intensities must be finite numbers")):
        args = list(base)
        if option in args:
            args[args.index(option) + 1] = path
        else:
            args += [option, path]
        assert one_error_line(run_taoreg(args)) == says
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, message", [
    (["-taoreg_E0", "10,9:30"], "-taoreg_E0: label 9 is not a region of the mesh of moving labels image"),
    (["-taoreg_force_labels", "7"], "-taoreg_force_labels: label 7 is not a region of the mesh of moving labels image"),
])
def test_a_label_no_region_will_have_is_refused_before_the_meshing(tmp_path, extra, message):
    """From label images, the regions the mesh will have (the organs, the tissue, the fixed
    labels present) are known before the meshing: a per-label option naming none of them
    is refused then, not after the mesh was made."""
    r = run_taoreg(image_case(str(tmp_path)) + extra)
    assert one_error_line(r).startswith(message) and "(regions: 1, 2, 5)" in r.stderr, r.stderr
    assert "meshed" not in r.stdout and not os.path.exists(tmp_path / "out")


def test_a_dicom_series_folder_is_chosen_by_its_uid(tmp_path):
    """A folder of two DICOM series as the moving image: refused in one line listing the UIDs
    and naming -taoreg_dicom_series; with the option, the series named is read (here, one
    that lies beside the labels: refused for covering none of them, with both extents)."""
    from tests.imaging.test_checks import UIDS, write_series

    folder = tmp_path / "dcm"
    write_series(folder, np.zeros((4, 5, 6)), UIDS[0])
    write_series(folder, np.zeros((4, 5, 6)), UIDS[1], origin=(100.0, 0.0, 0.0))
    args = image_case(str(tmp_path)) + ["-taoreg_moving_image", str(folder)]
    assert one_error_line(run_taoreg(args)) == (f"moving image {folder} holds 2 DICOM series and -taoreg_dicom_series "
                                                f"names none of them: choose one by its UID ({UIDS[0]}, {UIDS[1]})")
    assert one_error_line(run_taoreg(args + ["-taoreg_dicom_series", UIDS[1]])) == (
        f"moving image {folder} covers 0% of moving labels {tmp_path / 'moving.nii.gz'} (image x 100..105, y 0..4, "
        f"z 0..6 mm; labels x 0..29, y 0..29, z 0..28 mm): the warped image would be mostly fill; is it the image "
        f"of these labels, in the same frame?")
    assert not (tmp_path / "out").exists()
