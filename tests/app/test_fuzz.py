"""Fuzzing the inputs: corrupt meshes, label images and options files end cleanly.

Each case starts from a small valid input built here, corrupts it in one way (seeded, so the
same bytes every run) and runs the command line.  A run must end within TIME_LIMIT seconds in
one of two ways:

(a) a clear error: exit status 2, stderr exactly one line "taoreg: error: ..." naming the
    offending file or option, no traceback, and the output folder either absent or holding only
    what a previous complete run left there;
(b) a finished run: a summary.json, and exit status 0, or 4 when its map inverts elements
    (written, flagged not physically valid).

Never a crash (a signal), a hang, a traceback, or a half-written output folder.  Cases marked
must_fail are inputs that are certainly wrong, for which (b) is a silently wrong result.
"""
import json
import os
import shutil
import subprocess
import sys
import time
from types import SimpleNamespace

import meshio
import numpy as np
import pytest
import SimpleITK as sitk

from tests.helpers.cli import env
from tests.helpers.meshes import box_mesh

TIME_LIMIT = 60  # seconds per run; the valid runs below take 1-4 s


def run(args, cwd=None):
    """Like tests.helpers.cli.run_taoreg, but stdout/stderr are read as bytes: a corrupt input may make
    the program print bytes that are not UTF-8, which text=True would turn into an error of
    the test itself.  Returns (returncode or 'timeout', stdout, stderr, seconds)."""
    cmd = [sys.executable, "-m", "taoreg", *args]
    t = time.time()
    try:
        p = subprocess.run(cmd, cwd=cwd, env=env(), capture_output=True, timeout=TIME_LIMIT)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = "timeout", e.stdout or b"", e.stderr or b""
    return rc, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"), time.time() - t


# ------------------------------------------------------------------ corruption helpers
def flip(data, rng, n, lo=0, hi=None):
    """XOR n random bytes in data[lo:hi] with random non-zero values."""
    b = bytearray(data)
    hi = len(b) if hi is None else hi
    for i in rng.choice(np.arange(lo, hi), size=min(n, hi - lo), replace=False):
        b[i] ^= int(rng.integers(1, 256))
    return bytes(b)


def truncate(data, rng, lo=0, hi=None):
    """data cut at a random point in [lo, hi) (never the whole file)."""
    hi = len(data) if hi is None else hi
    return data[:int(rng.integers(lo, hi))]


def box():
    return box_mesh((3, 3, 3), (6.0, 6.0, 6.0), regions=lambda c: 1 + (c[:, 0] > 3))


def write_mesh(path, points, tets, regions):
    """.vtu/.xdmf with a 'region' array, .msh as gmsh 2.2 ASCII with physical ids."""
    path = str(path)
    if path.endswith(".msh"):
        cd = {"gmsh:physical": [regions], "gmsh:geometrical": [regions]}
        meshio.write(path, meshio.Mesh(points, [("tetra", tets)], cell_data=cd), file_format="gmsh22",
                     binary=False)
    else:
        meshio.write(path, meshio.Mesh(points, [("tetra", tets)], cell_data={"region": [regions]}))
    return path


def valid_mesh(folder, name):
    b = box()
    return write_mesh(os.path.join(folder, name), b.points, b.tets, b.regions)


def label_arrays():
    """Moving and reference label arrays [z, y, x]: tissue 1, an organ box 2 (shifted by one
    voxel in the reference) and a bone box 5."""
    mov = np.ones((15, 30, 30), np.uint8)
    mov[4:11, 8:16, 8:16] = 2
    mov[4:11, 18:24, 18:24] = 5
    ref = np.ones_like(mov)
    ref[4:11, 9:17, 8:16] = 2
    ref[4:11, 18:24, 18:24] = 5
    return mov, ref


def write_image(path, arr, spacing=(1.0, 1.0, 2.0), origin=None):
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing(spacing)
    if origin is not None:
        img.SetOrigin(origin)
    sitk.WriteImage(img, str(path))
    return str(path)


def write_mha(path, arr, spacing="1 1 2", extra="", element_type="MET_UCHAR", dims=None):
    """A MetaImage written by hand: its header is text, so any value can be put in it."""
    dims = dims or " ".join(str(s) for s in arr.shape[::-1])
    header = (f"ObjectType = Image\nNDims = {len(arr.shape)}\nDimSize = {dims}\n"
              f"ElementSpacing = {spacing}\n{extra}ElementType = {element_type}\nElementDataFile = LOCAL\n")
    with open(path, "wb") as f:
        f.write(header.encode() + np.ascontiguousarray(arr).tobytes())
    return str(path)


def forward(mesh):
    return ["-taoreg_mode", "forward", "-taoreg_moving_mesh", str(mesh), "-taoreg_fix_outer_boundary",
            "-taoreg_pressure", "2:1"]


def register(moving, reference):
    """A short registration of two label images; no report.png (4 of a run's 5 s here; the
    report's tests are tests/imaging/test_report.py and test_pipeline.py)."""
    return ["-taoreg_moving_labels", str(moving), "-taoreg_reference_labels", str(reference),
            "-taoreg_fixed_labels", "5", "-taoreg_alternate_cycles", "1", "-taoreg_alternate_its", "2",
            "-taoreg_mesh_size", "3", "-taoreg_margin", "10", "-taoreg_pressure_modes", "1", "-taoreg_report", "0"]


def options_lines(args):
    """['-a', 'x', '-b'] -> '-a x\\n-b\\n' (one option per line, as in an options file)."""
    lines = []
    for a in args:
        if a.startswith("-"):
            lines.append(a)
        else:
            lines[-1] += " " + a
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ valid inputs and runs
@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    """The valid inputs, one complete run of each mode (its folder is copied into the output
    folder of every other case, as 'a previous complete run'), and the valid options files."""
    d = tmp_path_factory.mktemp("fuzz_valid")
    w = SimpleNamespace(dir=d, runs={})
    w.mesh = {ext: valid_mesh(d, "box" + ext) for ext in (".vtu", ".msh", ".xdmf")}
    mov, ref = label_arrays()
    w.moving = {e: write_image(d / f"moving{e}", mov) for e in (".nii.gz", ".mha", ".nrrd")}
    w.reference = {e: write_image(d / f"reference{e}", ref) for e in (".nii.gz", ".mha", ".nrrd")}
    # Paths in the options files are relative to the folder the runs start in (ws.dir), so that
    # the files, and so the bytes a seed corrupts, are the same wherever pytest puts tmp_path.
    w.forward_opts = d / "forward.opts"
    w.forward_opts.write_text("# a forward simulation of the box\n" + options_lines(
        forward("box.vtu") + ["-taoreg_E0", "10,2:30"]))
    w.register_opts = d / "register.opts"
    w.register_opts.write_text(options_lines(register("moving.nii.gz", "reference.nii.gz")))
    # the valid runs: every mesh format, every image format, both options files
    valid = {"forward": ["-options_file", str(w.forward_opts)],
             "forward_msh": forward(w.mesh[".msh"]), "forward_xdmf": forward(w.mesh[".xdmf"]),
             "register": ["-options_file", str(w.register_opts)],
             "register_mha_nrrd": register(w.moving[".mha"], w.reference[".nrrd"])}
    for name, args in valid.items():
        out = d / f"valid_{name}"
        w.runs[name] = (run(args + ["-taoreg_output", str(out)], cwd=d), out)
    w.previous = {"forward": d / "valid_forward", "register": d / "valid_register"}
    return w


@pytest.mark.parametrize("name", ["forward", "forward_msh", "forward_xdmf", "register", "register_mha_nrrd"])
def test_valid_inputs_run(ws, name):
    (rc, out, err, secs), folder = ws.runs[name]
    assert rc == 0, f"valid run {name}: rc={rc}\n{err[-3000:]}"
    assert (folder / "summary.json").exists() and secs < TIME_LIMIT / 2, (name, secs)
    assert err.strip() == "", f"valid run {name} wrote to stderr:\n{err[-3000:]}"


# ------------------------------------------------------------------ the corruption cases
CASES = {}  # name -> (family, seed, must_fail, build); build(ws, folder, rng) -> (args, names, mode)


def case(family, *seeds, must_fail=False):
    """Register fn as one case per seed (named fn_SEED when there are several)."""
    def deco(fn):
        for seed in seeds:
            CASES[fn.__name__ if len(seeds) == 1 else f"{fn.__name__}_{seed}"] = (family, seed, must_fail, fn)
        return fn
    return deco


# Meshes.  A mesh from another tool, or copied over a flaky network, can be cut short or
# damaged; meshio raises anything from ValueError to IndexError, or reads nonsense without a
# complaint.  taoreg must refuse it with the file's name, not solve on garbage or die in numpy.
def mesh_case(folder, ext, corrupt):
    """The valid box written as ext, then corrupt(bytes) -> bytes applied to the file."""
    path = valid_mesh(folder, "bad" + ext)
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(corrupt(data))
    return path


def mesh_names(path):
    """What the message may name: the mesh file, or for .xdmf also its heavy-data .h5 file."""
    name = os.path.basename(path)
    return [name, name[:-5] + ".h5"] if name.endswith(".xdmf") else [name]


def forward_run(path):
    """A forward run on the mesh at path: its arguments, the names its error may give, the mode."""
    return forward(path), mesh_names(path), "forward"


def mesh_from_arrays(folder, name, edit):
    """The valid box's arrays, changed by edit(points, tets, regions) -> (points, tets, regions)."""
    b = box()
    p, t, r = edit(b.points.copy(), b.tets.copy(), b.regions.copy())
    return write_mesh(os.path.join(folder, name), p, t, r)


@case("mesh", 11)
def vtu_truncated(ws, d, rng):
    path = mesh_case(d, ".vtu", lambda b: truncate(b, rng, 1))
    return forward_run(path)


@case("mesh", 12)
def msh_truncated(ws, d, rng):
    # inside the $Elements section: nodes complete, elements cut short
    path = mesh_case(d, ".msh", lambda b: truncate(b, rng, b.index(b"$Elements") + 12, len(b) - 14))
    return forward_run(path)


@case("mesh", 13)
def xdmf_h5_truncated(ws, d, rng):
    path = valid_mesh(d, "bad.xdmf")
    h5 = path[:-5] + ".h5"
    data = open(h5, "rb").read()
    open(h5, "wb").write(truncate(data, rng, 512))
    return forward_run(path)


@case("mesh", 14)
def vtu_flipped(ws, d, rng):
    path = mesh_case(d, ".vtu", lambda b: flip(b, rng, 4))
    return forward_run(path)


@case("mesh", 15, 108)
def msh_flipped(ws, d, rng):
    path = mesh_case(d, ".msh", lambda b: flip(b, rng, 6))
    return forward_run(path)


@case("mesh", 16)
def msh_zeros(ws, d, rng):
    path = mesh_case(d, ".msh", lambda b: bytes(len(b)))
    return forward_run(path)


@case("mesh", 17, must_fail=True)
def vtu_empty(ws, d, rng):
    path = mesh_case(d, ".vtu", lambda b: b"")
    return forward_run(path)


@case("mesh", 18, must_fail=True)
def vtu_nan_coordinates(ws, d, rng):
    def edit(p, t, r):
        p[rng.integers(len(p)), rng.integers(3)] = np.nan
        return p, t, r
    path = mesh_from_arrays(d, "nan.vtu", edit)
    return forward_run(path)


@case("mesh", 19, must_fail=True)
def msh_inf_coordinates(ws, d, rng):
    def edit(p, t, r):
        p[rng.integers(len(p)), rng.integers(3)] = -np.inf
        return p, t, r
    path = mesh_from_arrays(d, "inf.msh", edit)
    return forward_run(path)


@case("mesh", 20, must_fail=True)
def xdmf_degenerate_tet(ws, d, rng):
    def edit(p, t, r):
        i = rng.integers(len(t))
        t[i, 3] = t[i, 2]  # a repeated node: zero volume
        return p, t, r
    path = mesh_from_arrays(d, "flat.xdmf", edit)
    return forward_run(path)


@case("mesh", 21, must_fail=True)
def msh_node_out_of_range(ws, d, rng):
    def edit(p, t, r):
        t[rng.integers(len(t)), rng.integers(4)] = 999  # there are 64 nodes
        return p, t, r
    path = mesh_from_arrays(d, "range.msh", edit)
    return forward_run(path)


@case("mesh", 22, must_fail=True)
def vtu_negative_node_index(ws, d, rng):
    # -1 is the trap: numpy indexing takes it as the last node instead of failing
    def edit(p, t, r):
        t[rng.integers(len(t)), rng.integers(4)] = -1
        return p, t, r
    path = mesh_from_arrays(d, "negative.vtu", edit)
    return forward_run(path)


@case("mesh", 23, must_fail=True)
def vtu_fractional_regions(ws, d, rng):
    # region ids of the wrong type: 1.5 is no region; casting it to 1 would mislabel cells
    def edit(p, t, r):
        r = r.astype(np.float64)
        r[rng.integers(len(r))] = 1.5
        return p, t, r
    path = mesh_from_arrays(d, "float.vtu", edit)
    return forward_run(path)


@case("mesh", 24, must_fail=True)
def xdmf_missing_h5(ws, d, rng):
    # the heavy-data file of an .xdmf left behind when the mesh was copied
    path = valid_mesh(d, "alone.xdmf")
    os.remove(path[:-5] + ".h5")
    return forward_run(path)


# Label images.  A segmentation exported by another program may be truncated, have a header
# with impossible geometry (NaN or zero spacing, a singular direction), the wrong number of
# dimensions or components, or hold values that are not labels.  ITK reads some of these
# without complaint; taoreg must refuse them with the image's name before meshing nonsense.
def image_case(ws, d, which, path):
    """Registration args with the given image as the moving or the reference one."""
    if which == "moving":
        return register(path, ws.reference[".nii.gz"]), [os.path.basename(path)], "register"
    return register(ws.moving[".nii.gz"], path), [os.path.basename(path)], "register"


def corrupt_copy(src, dst, corrupt):
    data = open(src, "rb").read()
    open(dst, "wb").write(corrupt(data))
    return str(dst)


def header_end(data):
    return data.index(b"ElementDataFile = LOCAL\n") + 24 if data.startswith(b"ObjectType") else data.index(b"\n\n") + 2


@case("image", 31, must_fail=True)
def nii_truncated(ws, d, rng):
    path = corrupt_copy(ws.reference[".nii.gz"], d / "cut_reference.nii.gz", lambda b: truncate(b, rng, 10))
    return image_case(ws, d, "reference", path)


@case("image", 32, must_fail=True)
def mha_truncated_data(ws, d, rng):
    path = corrupt_copy(ws.moving[".mha"], d / "cut_moving.mha",
                        lambda b: truncate(b, rng, header_end(b) + 1))
    return image_case(ws, d, "moving", path)


@case("image", 33)
def nrrd_header_flipped(ws, d, rng):
    path = corrupt_copy(ws.reference[".nrrd"], d / "flip_reference.nrrd",
                        lambda b: flip(b, rng, 3, 0, header_end(b)))
    return image_case(ws, d, "reference", path)


@case("image", 301)
def nii_header_flipped(ws, d, rng):
    # damage inside a valid gzip stream: the 348-byte NIfTI header itself (dims, datatype, ...)
    import gzip
    path = corrupt_copy(ws.moving[".nii.gz"], d / "flip_moving.nii.gz",
                        lambda b: gzip.compress(flip(gzip.decompress(b), rng, 2, 0, 348)))
    return image_case(ws, d, "moving", path)


@case("image", 302)
def mha_header_flipped(ws, d, rng):
    path = corrupt_copy(ws.reference[".mha"], d / "flip_reference.mha",
                        lambda b: flip(b, rng, 2, 0, header_end(b)))
    return image_case(ws, d, "reference", path)


@case("image", 34, must_fail=True)
def mha_nan_spacing(ws, d, rng):
    mov, _ = label_arrays()
    return image_case(ws, d, "moving", write_mha(d / "nan_spacing.mha", mov, spacing="nan 1 2"))


@case("image", 35, must_fail=True)
def mha_zero_spacing(ws, d, rng):
    _, ref = label_arrays()
    return image_case(ws, d, "reference", write_mha(d / "zero_spacing.mha", ref, spacing="1 0 2"))


@case("image", 36, must_fail=True)
def mha_singular_direction(ws, d, rng):
    mov, _ = label_arrays()
    path = write_mha(d / "singular.mha", mov, extra="TransformMatrix = 1 0 0 1 0 0 0 0 1\n")
    return image_case(ws, d, "moving", path)


@case("image", 37, must_fail=True)
def image_2d(ws, d, rng):
    _, ref = label_arrays()
    return image_case(ws, d, "reference", write_image(d / "slice.nii.gz", ref[7], spacing=(1.0, 1.0)))


@case("image", 38, must_fail=True)
def image_4d(ws, d, rng):
    mov, _ = label_arrays()
    img = sitk.GetImageFromArray(mov)
    img4 = sitk.JoinSeries([img, img])
    sitk.WriteImage(img4, str(d / "series.nii.gz"))
    return image_case(ws, d, "moving", str(d / "series.nii.gz"))


@case("image", 39, must_fail=True)
def vector_image(ws, d, rng):
    _, ref = label_arrays()
    img = sitk.GetImageFromArray(ref)
    img.SetSpacing((1.0, 1.0, 2.0))
    sitk.WriteImage(sitk.Compose(img, img, img), str(d / "vector.mha"))
    return image_case(ws, d, "reference", str(d / "vector.mha"))


@case("image", 40, must_fail=True)
def float_labels_fractional(ws, d, rng):
    mov, _ = label_arrays()
    f = mov.astype(np.float32)
    f[f == 2] = 2.5  # a resampled (interpolated) segmentation
    return image_case(ws, d, "moving", write_image(d / "fractional.nrrd", f))


@case("image", 41, must_fail=True)
def float_labels_nan_inf(ws, d, rng):
    _, ref = label_arrays()
    f = ref.astype(np.float32)
    idx = rng.choice(f.size, 20, replace=False)
    f.flat[idx[:10]] = np.nan
    f.flat[idx[10:]] = np.inf
    # .nrrd, not .nii.gz: ITK's NIfTI reader turns NaN and inf voxels into 0 before taoreg sees them
    return image_case(ws, d, "reference", write_image(d / "nonfinite.nrrd", f))


@case("image", 42, must_fail=True)
def organ_missing(ws, d, rng):
    _, ref = label_arrays()
    ref[ref == 2] = 1
    return image_case(ws, d, "reference", write_image(d / "no_organ.nii.gz", ref))


@case("image", 43, must_fail=True)
def disjoint_extents(ws, d, rng):
    _, ref = label_arrays()
    return image_case(ws, d, "reference", write_image(d / "far.mha", ref, origin=(500.0, -300.0, 0.0)))


@case("image", 44, must_fail=True)
def mha_empty(ws, d, rng):
    (d / "empty.mha").write_bytes(b"")
    return image_case(ws, d, "moving", str(d / "empty.mha"))


# Options files.  They are edited by hand: typos, values of the wrong type, lines cut or
# pasted twice, or the wrong file given.  PETSc reads them before taoreg sees anything, so
# both layers must turn each mistake into one line naming the option or the file.
def options_case(ws, d, text_or_bytes, base="forward"):
    """-options_file with the given content (the output folder comes after it, on the command line)."""
    path = d / ("bad.opts" if base == "forward" else "bad_register.opts")
    data = text_or_bytes.encode() if isinstance(text_or_bytes, str) else text_or_bytes
    path.write_bytes(data)
    original = (ws.forward_opts if base == "forward" else ws.register_opts).read_bytes()
    # the message may name an option or path of the damaged file, or one that the damage removed
    tokens = [t for t in (data + b" " + original).decode("latin-1").split()
              if len(t) > 2 and (t.startswith("-") or "." in t)]  # options and file names
    return ["-options_file", str(path)], [path.name] + tokens, base


def forward_text(ws):
    return ws.forward_opts.read_text()


def register_text(ws):
    return ws.register_opts.read_text()


@case("options", 101, 104, 108)
def opts_flipped(ws, d, rng):
    return options_case(ws, d, flip(forward_text(ws).encode(), rng, 3))


@case("options", 101, 107)
def opts_truncated(ws, d, rng):
    return options_case(ws, d, truncate(forward_text(ws).encode(), rng, 1))


@case("options", 53, must_fail=True)
def opts_misspelled(ws, d, rng):
    args, _, mode = options_case(ws, d, forward_text(ws).replace("-taoreg_pressure", "-taoreg_presure"))
    return args, ["-taoreg_presure"], mode


@case("options", 54, must_fail=True)
def opts_text_for_number(ws, d, rng):
    args, _, mode = options_case(ws, d, forward_text(ws).replace("10,2:30", "10,2:thirty"))
    return args, ["-taoreg_E0"], mode


@case("options", 55, must_fail=True)
def opts_nan_value(ws, d, rng):
    args, _, mode = options_case(ws, d, forward_text(ws) + "-taoreg_poisson nan\n")
    return args, ["-taoreg_poisson"], mode


@case("options", 56, must_fail=True)
def opts_inf_value(ws, d, rng):
    args, _, mode = options_case(ws, d, register_text(ws) + "-taoreg_margin inf\n", "register")
    return args, ["-taoreg_margin"], mode


@case("options", 57, must_fail=True)
def opts_negative_size(ws, d, rng):
    args, _, mode = options_case(ws, d, register_text(ws).replace("-taoreg_mesh_size 3", "-taoreg_mesh_size -3"),
                                 "register")
    return args, ["-taoreg_mesh_size"], mode


@case("options", 70, must_fail=True)
def opts_exude_bound_out_of_range(ws, d, rng):
    args, _, mode = options_case(ws, d, register_text(ws) + "-taoreg_mesh_exude_bound 120\n", "register")
    return args, ["-taoreg_mesh_exude_bound"], mode


@case("options", 58, must_fail=True)
def opts_huge_int(ws, d, rng):
    # more than a C int (and an int64) holds: must not overflow inside PETSc/TAO
    text = register_text(ws).replace("-taoreg_alternate_its 2", "-taoreg_alternate_its 99999999999999999999999")
    args, _, mode = options_case(ws, d, text, "register")
    return args, ["-taoreg_alternate_its"], mode


@case("options", 59, must_fail=True)
def opts_empty_value(ws, d, rng):
    text = "\n".join(ln.split()[0] if ln.startswith("-taoreg_moving_mesh") else ln
                     for ln in forward_text(ws).splitlines()) + "\n"
    args, _, mode = options_case(ws, d, text)
    return args, ["-taoreg_moving_mesh"], mode


@case("options", 60)
def opts_duplicated(ws, d, rng):
    # a line pasted twice with another value: PETSc keeps the last one, a valid run
    return options_case(ws, d, forward_text(ws) + "-taoreg_pressure 2:3\n-taoreg_E0 10,2:30\n")


@case("options", 61, must_fail=True)
def opts_binary_garbage(ws, d, rng):
    return options_case(ws, d, rng.integers(0, 256, 600, dtype=np.uint8).tobytes())


@case("options", 62, must_fail=True)
def opts_nonexistent_file(ws, d, rng):
    path = d / "no_such.opts"
    return ["-options_file", str(path)], [path.name], "forward"


@case("options", 63)
def opts_includes_itself(ws, d, rng):
    # an options file that names itself in -options_file: must not recurse forever
    path = d / "bad.opts"
    args, names, mode = options_case(ws, d, forward_text(ws) + f"-options_file {path}\n")
    return args, names, mode


# ------------------------------------------------------------------ the test
def listing(folder):
    """Every file under folder (hidden ones and sub-folders included), relative paths."""
    return sorted(os.path.relpath(os.path.join(r, f), folder) for r, _, fs in os.walk(folder) for f in fs)


@pytest.mark.parametrize("name", list(CASES))
def test_corrupt_input_ends_cleanly(ws, tmp_path, name):
    family, seed, must_fail, build = CASES[name]
    rng = np.random.default_rng(seed)
    args, names, mode = build(ws, tmp_path, rng)
    (valid_rc, *_), _ = ws.runs[mode]
    if valid_rc != 0:
        pytest.skip(f"the valid {mode} run failed (see test_valid_inputs_run); corrupt inputs tell nothing")
    out = tmp_path / "out"
    before = []
    if list(CASES).index(name) % 2 == 0:  # every other case: a previous complete run is there
        shutil.copytree(ws.previous[mode], out)
        before = listing(out)
    rc, stdout, stderr, secs = run(args + ["-taoreg_output", str(out)], cwd=ws.dir)
    print(f"[fuzz] {family:7s} {name:26s} rc={rc} {secs:5.1f}s stderr: {stderr.strip()[:300]!r}")

    problems = []
    if "Traceback" in stderr:
        problems.append("a traceback on stderr")
    if rc == "timeout":
        problems.append(f"no end within {TIME_LIMIT} s (a hang)")
    elif rc < 0:
        problems.append(f"killed by signal {-rc} (a crash)")
    elif rc in (0, 4) and must_fail:
        problems.append(f"exit status {rc} for an input that is certainly wrong (a silently wrong run)")
    elif rc in (0, 4):
        summary = out / "summary.json"
        if not summary.exists():
            problems.append(f"exit status {rc} but no summary.json")
        elif json.loads(summary.read_text()).get("physically_valid", True) != (rc == 0):
            problems.append(f"exit status {rc} but physically_valid is not {rc == 0}")
    else:
        if rc != 2:
            problems.append(f"exit status {rc}, not 2")
        lines = [ln for ln in stderr.split("\n") if ln.strip()]
        if len(lines) != 1 or len(stderr.strip("\n").split("\n")) != 1:
            problems.append(f"stderr has {len(lines)} non-empty lines, not one")
        mine = [ln for ln in lines if ln.startswith("taoreg: error:")]
        if not mine:
            problems.append("no line starts with 'taoreg: error:'")
        elif not any(n in mine[0] for n in names):
            problems.append(f"the message names none of {names[:6]}")
        left = listing(out) if out.exists() else []
        if left != before:
            problems.append(f"output folder changed: {sorted(set(left) ^ set(before))}")
        elif (out / "summary.json").exists():
            json.loads((out / "summary.json").read_text())  # still the previous, complete one
    shown = stderr if len(stderr) < 4000 else stderr[:2000] + "\n[...]\n" + stderr[-2000:]
    assert not problems, (f"case {name} ({family}): rc={rc}, {secs:.1f} s: " + "; ".join(problems)
                          + f"\n--- stderr ---\n{shown}")
