"""What `python -m taoreg` runs: a forward simulation, a registration of a mesh to surfaces
or of label images, or a result applied to other data (taoreg.app.apply).  Each mode reads
its options into settings, checks that every option given is used, claims the output
folder before any work (check_output: it is held to the end, and a run that writes no
results leaves nothing there), calls the library, writes the results and prints where
they are.  A registration records the SHA-256 of each of its input files in its
checkpoints (registration_inputs), and a restart on other inputs is refused; every mode
writes with its results what was run (taoreg.app.provenance).
"""
import os
import shutil
import sys
import tempfile
import time

import numpy as np

from .. import output
from ..errors import Alert, InputError, SolverError
from ..fem import boundary
from ..fem.forward import ModelSettings
from ..fem.simulation import simulate
from ..inverse.settings import RegistrationSettings
from ..labels import label_text
from ..mesh.io import read_mesh
from ..mesh.labels import MeshingSettings
from ..parallel import on_root, print0
from . import checkpoint
from .console import recorded
from .options import printable
from .provenance import run_provenance

# The exit status of a registration whose map inverts elements (written, flagged invalid).
NOT_PHYSICAL = 4
# What to try when the elasticity solver fails.
SOLVER_HINT = "or try -options_file options/direct.opts"


def dispatch(comm, opts):
    """taoreg's command line: a registration, one forward simulation, or a result applied to
    other data (-taoreg_mode)."""
    if opts["mode"] == "forward":
        return run_forward(comm, opts)
    if opts["mode"] == "apply":
        from .apply import run_apply

        return run_apply(comm, opts, check_output)
    if opts["moving_labels"] is not None:
        res = run_image_registration(comm, opts)
    else:
        res = run_mesh_registration(comm, opts)
    # solver trouble: the best result so far is written, but the run did not finish
    if res.solver_failure:
        return SolverError.exit_status
    # written, but folded: a script must not take it for a good registration
    return NOT_PHYSICAL if res.summary.get("inverted_elements") else 0


def progress(comm, opts):
    """The log of the library calls: rank 0 prints its lines with their parameters as
    options and control characters escaped (a newline or an ESC in a label name or a path:
    no line of the library is meant to span several), progress lines on stdout (none with
    -taoreg_quiet), warnings and why a run stopped early or failed (taoreg.errors.Alert) on
    stderr, also with -taoreg_quiet."""
    quiet = opts["quiet"]

    def log(text):
        alert = isinstance(text, Alert)
        if alert or not quiet:
            print0(comm, printable(opts.render(text), None), file=sys.stderr if alert else sys.stdout)

    return log


def moving_mesh(opts):
    """The moving mesh's file and region key (the mode reads it on rank 0)."""
    if opts["moving_mesh"] is None:
        raise InputError("no moving anatomy: set -taoreg_moving_labels FILE (a label image) or "
                         "-taoreg_moving_mesh FILE (.msh, .vtu, .xdmf)", collective=True)
    return opts["moving_mesh"], opts["region_key"]


def print_notes(comm, mesh):
    """What reading the mesh changed (reoriented tetrahedra, dropped nodes), rank 0."""
    if comm.rank == 0:
        for note in mesh.notes:
            print(printable(f"taoreg: {mesh.source}: {note}", None), flush=True)


def check_output(comm, folder, need_bytes=0, restart=None, checkpoints=True, quiet=False):
    """Claim the output folder for the run (rank 0; taoreg.output.Claim), before any work:
    refuse in one line a folder that is a file or a dangling symbolic link, cannot be made
    or written into, is held by another run, holds a lock file that is not a regular one, or
    lacks the space the results need (need_bytes, an estimate).  The claim is held to the
    process's end; a run that ends without writing its results removes what the claim made
    (the folder, its lock file), so that a run refused later for bad input leaves nothing.
    checkpoints (a registration): remove the temporary files a killed checkpoint write left,
    and say so when the folder's checkpoint.h5 is not the one resumed (restart) and this run
    will replace it (not with quiet)."""
    def check():
        held, taken = output.claim(folder, label=f"`output` {folder}")
        try:
            # os.access says yes to root everywhere: a file made and removed is the real test
            # (an immutable folder, /proc, a read-only mount)
            try:
                fd, probe = tempfile.mkstemp(prefix=".taoreg-probe-", dir=folder)
                os.close(fd)
                os.remove(probe)
            except OSError as exc:
                raise InputError(f"`output` {folder}: cannot make or write into it ({exc.strerror or exc})") from None
            output.check_journal(folder)  # a planted one is refused now, not after the work
            if checkpoints:
                checkpoint.remove_stale(folder)
                replaced_checkpoint(folder, restart, quiet)
            free = shutil.disk_usage(folder).free
            if need_bytes > free:
                raise InputError(f"`output` {folder}: the results need about {need_bytes / 2**20:.0f} MB, "
                                 f"and {folder} has {free / 2**20:.0f} MB free")
        except BaseException:
            if taken:
                held.release()
            raise

    on_root(comm, check)


def replaced_checkpoint(folder, restart, quiet=False):
    """Rank 0: a line on the console when folder holds a checkpoint.h5 that this run will
    replace without resuming it; refuse one that is a folder (it could not be replaced)."""
    path = os.path.join(folder, checkpoint.NAME)
    if not os.path.lexists(path):
        return
    if os.path.isdir(path) and not os.path.islink(path):
        raise InputError(f"`output` {folder} holds a folder {checkpoint.NAME}, where the checkpoint goes: "
                         f"remove it or choose another `output`")
    if quiet or (restart is not None and os.path.exists(restart) and os.path.samefile(restart, path)):
        return
    print(f"taoreg: {path} exists (an earlier run's checkpoint): this run replaces it; to resume that run "
          f"instead, run with -taoreg_restart {path}", flush=True)


# Bytes per voxel of the image results, uncompressed (an upper bound).  Per reference voxel:
# the field and transform.h5 (3 float64 each), the Jacobian (float32), the warped labels
# (int32), the mask (uint8) and, with a moving image, the warped image (float64); per moving
# voxel: the inverse field and inverse_transform.h5, its mask.
RESULT_BYTES_PER_VOXEL = {"reference": 57, "moving": 49, "warped image": 8}
# The reference surfaces made from the reference labels (STL, 50 bytes a triangle): an
# allowance per reference voxel, for all organs (0.9 to 2.6 bytes on the tests' images).
SURFACE_BYTES_PER_VOXEL = 8
# The results besides the images and the mesh's: summary.json, taoreg.log, the XDMF files,
# report.png (about 130 kB).
RESULT_BYTES_SMALL = 2 * 2**20
# A file given as input and written again among the results (a reference surface as STL,
# the landmarks with their moved points), at most this many times its size.
RESULT_BYTES_PER_INPUT_BYTE = 4


def results_size(reference_path, moving_path, moving_image=None, reference_surfaces=None, landmarks=None):
    """Rank 0: an upper bound of the bytes the results of a registration of label images take
    before the mesh is known: the images, from the label images' headers; the reference
    surfaces; the landmarks; the small files (0 when a header cannot be read: reading it later
    says why).  The mesh's files are counted once it is known (mesh_results_size, at the
    first checkpoint)."""
    from ..imaging.io import header_size
    from ..quiet import captured_stderr

    total = RESULT_BYTES_SMALL
    voxels = {}
    for which, path in (("reference", reference_path), ("moving", moving_path)):
        if path is None:
            continue
        try:
            with captured_stderr():  # ITK's readers complain on the console; reading it later says why
                size, _ = header_size(path)
        except RuntimeError:
            return 0
        voxels[which] = int(np.prod(size, dtype=np.float64))
        total += voxels[which] * RESULT_BYTES_PER_VOXEL[which]
    if moving_image is not None:
        total += voxels.get("reference", 0) * RESULT_BYTES_PER_VOXEL["warped image"]
    given = list((reference_surfaces or {}).values()) + ([landmarks] if landmarks else [])
    total += sum(RESULT_BYTES_PER_INPUT_BYTE * _file_size(p) for p in given)
    if not reference_surfaces:
        total += voxels.get("reference", 0) * SURFACE_BYTES_PER_VOXEL
    return total


def _file_size(path):
    try:
        return os.path.getsize(path)
    except OSError:
        return 0  # reading it later says why


def mesh_results_size(n_nodes, n_tets, images=False, vtu=False):
    """An upper bound of the bytes of the results that hold the mesh: result.h5 (points,
    displacement and force per node; tetrahedra, region and E per tetrahedron, in 8-byte
    numbers), the checkpoint (forces per node), result.vtu (vtu: the same, base64) and, for
    a registration of images (images), moving_mesh.h5 and the moving and registered organ
    surfaces (STL, 50 bytes a triangle; all organs' surfaces together counted at 4
    triangles per node: a closed surface on n nodes has 2n - 4)."""
    V, T = int(n_nodes), int(n_tets)

    def h5(*shapes):  # arrays of 8-byte numbers of these shapes, never allocated
        return output.hdf5_bytes([np.broadcast_to(np.float64(0), shape) for shape in shapes])

    total = h5((V, 3), (V, 3), (V, 3), (T, 4), (T,), (T,)) + h5((V,), (V, 3))
    if vtu:
        total += int((V * 72 + T * 57) * 4 / 3) + 2**16
    if images:
        total += h5((V, 3), (T, 4), (T,)) + 2 * 50 * 4 * V + 2**14  # (+ the STL headers, 84 bytes each)
    return total


def stop_render(opts, res):
    """How the results show the stop reason: with the options, and after a solver failure
    with what to try."""
    if not res.solver_failure:
        return opts.render
    return lambda text: f"{opts.render(text)} ({SOLVER_HINT})"


def run_forward(comm, opts):
    """Forward simulation: given E and loads, solve K u = F and write the displacement."""
    t0 = time.perf_counter()
    path, key = moving_mesh(opts)
    settings = opts.settings(ModelSettings)
    pressure, nodal = opts["pressure"], opts["nodal_forces"]
    folder, names, quiet = opts["output"], opts["label_names"], opts["quiet"]
    opts.check_used()
    if not pressure and nodal is None:
        raise InputError("nothing to simulate: give -taoreg_pressure LABEL:kPa or -taoreg_nodal_forces FILE",
                         collective=True)
    check_output(comm, folder, checkpoints=False)
    inputs = on_root(comm, checkpoint.input_record, [("moving mesh", path), ("nodal forces", nodal)])
    mesh = on_root(comm, read_mesh, path, key)

    def loads():
        f = boundary.pressure_forces(mesh, pressure)
        if nodal is not None:
            f += boundary.read_nodal_forces(nodal, mesh)
        return f

    forces = on_root(comm, loads)
    t = time.perf_counter()
    sim = simulate(mesh, forces, settings, comm=comm)
    sim.setup_s += t - t0  # with reading the mesh and the loads
    if not quiet and comm.rank == 0:
        print_notes(comm, mesh)
        regions = ", ".join(label_text(l, names) for l in sim.E)
        print(printable(f"taoreg: {mesh.source}: {len(mesh.points)} nodes, {len(mesh.tets)} tetrahedra, "
                        f"regions {regions}; {sim.fixed_nodes} fixed nodes; {comm.size} rank(s)", None), flush=True)
    sim.write(folder, console=recorded, provenance=run_provenance(comm, opts, inputs))
    if not quiet and comm.rank == 0:
        umax = sim.summary()["max_displacement_mm"]
        print(f"taoreg: solved in {sim.solve_s:.2f} s ({sim.iterations} iterations); max |u| = {umax:.4g} mm")
        print(f"taoreg: wrote {os.path.join(folder, 'forward.xdmf')} (+ .h5) and "
              f"{os.path.join(folder, 'summary.json')}", flush=True)
    return 0


def registration_inputs(comm, opts, files, results_bytes=None):
    """The settings and the output folder of a registration, and start(): once the folder
    is claimed (check_output), the checkpoint hook, the state to resume from and the inputs'
    record (checkpoint.input_record, rank 0).

    files: the run's input files as (role, path) pairs (path None: not given), whose SHA-256
    the checkpoint records and a restart compares (they are read in start, after the claim:
    a run refused at the claim reads none); results_bytes(state): the bytes of the results
    for the mesh of a state (checked at the first checkpoint)."""
    settings = opts.settings(RegistrationSettings)
    folder, restart, changes = opts["output"], opts["restart"], opts["restart_changes"]

    def start():
        inputs = on_root(comm, checkpoint.input_record, files)
        resume = on_root(comm, resumable, restart, settings, changes, inputs) if restart else None
        return checkpoint.saver(comm, folder, settings, inputs, results_bytes), resume, inputs

    return settings, folder, start


def resumable(path, settings, accept_changes, inputs=None):
    """Rank 0: the checkpoint's state, refused when its run had other settings or other input
    files (unless accept_changes): resuming under other options or on other data would mix
    two registrations."""
    state = checkpoint.read(path)
    if accept_changes:
        return state
    parts = []
    changed = checkpoint.changed_inputs(state.inputs, inputs) if inputs is not None else []
    if changed:
        parts.append("for other inputs: " + ", ".join(changed))
    changed = checkpoint.changed_settings(state.settings, settings) if state.settings else []
    if changed:
        shown = "; ".join(changed[:6]) + (f"; and {len(changed) - 6} more" if len(changed) > 6 else "")
        parts.append(f"with other settings ({shown})")
    if parts:
        raise InputError(f"checkpoint {path} was written {', and '.join(parts)}; resume with the same inputs and "
                         f"options, or accept the changes with -taoreg_restart_changes")
    return state


def run_mesh_registration(comm, opts):
    """Registration of the moving mesh to reference organ surfaces."""
    from ..inverse.register import register_mesh
    from ..inverse.surfaces import read_surface

    path, key = moving_mesh(opts)
    files = opts["reference_surfaces"]
    if not files:
        raise InputError("no reference: set -taoreg_reference_surfaces LABEL:FILE,... (closed surfaces)",
                         collective=True)
    log, vtu = progress(comm, opts), opts["vtu"]
    inputs = [("moving mesh", path), *((f"reference surface {l}", p) for l, p in sorted(files.items()))]
    settings, folder, start = registration_inputs(
        comm, opts, inputs, lambda state: RESULT_BYTES_SMALL + mesh_results_size(state.n_nodes, state.n_tets, vtu=vtu))
    opts.check_used()
    check_output(comm, folder, RESULT_BYTES_SMALL, restart=opts["restart"], quiet=opts["quiet"])
    save, resume, recorded_inputs = start()
    mesh = on_root(comm, read_mesh, path, key)
    reference = on_root(comm, lambda: {int(l): read_surface(p) for l, p in files.items()})
    if not opts["quiet"]:
        print_notes(comm, mesh)
    res = register_mesh(mesh, reference, settings, comm=comm, log=log, on_phase_end=save, resume=resume)
    hint_after_solver_failure(log, res)
    res.write(folder, render=stop_render(opts, res), console=recorded, vtu=vtu,
              provenance=run_provenance(comm, opts, recorded_inputs, (checkpoint.NAME,)))
    log(f"taoreg: wrote {os.path.join(folder, 'result.h5')}, result.xdmf, options_used.opts and summary.json "
        f"in {time.perf_counter() - res.started:.1f} s")
    return res


def run_image_registration(comm, opts):
    """Registration with label images: mesh, reference surfaces, registration, ITK field,
    warped images, carried landmarks, metrics and report."""
    from ..imaging.inputs import RegistrationInputs
    from ..imaging.pipeline import register_images

    meshing = opts.settings(MeshingSettings)
    moving, reference = opts["moving_labels"], opts["reference_labels"]
    moving_image, landmarks, mesh = opts["moving_image"], opts["landmarks"], opts["moving_mesh"]
    truth = opts["reference_landmarks"]
    reference_image, pairs = opts["reference_image"], landmark_pairs_option(opts["landmark_pairs"])
    surfaces, report, outside, vtu = opts["reference_surfaces"], opts["report"], opts["outside_mesh"], opts["vtu"]
    image_format = opts["image_format"]
    given = RegistrationInputs(moving, reference, moving_image=moving_image, reference_image=reference_image,
                               landmarks=landmarks, reference_landmarks=truth, landmark_pairs=pairs,
                               moving_mesh=mesh, region_key=opts["region_key"] if mesh is not None else None,
                               reference_surfaces=surfaces, outside_mesh=outside,
                               dicom_series=opts["dicom_series"],
                               **({"default_value": opts["default_value"]} if moving_image is not None else {}),
                               **({"csv_coordinates": opts["csv_coordinates"]} if landmarks or truth or pairs else {}))
    log = progress(comm, opts)
    inputs = [("moving labels", moving), ("reference labels", reference), ("moving mesh", mesh),
              *((f"reference surface {l}", p) for l, p in sorted((surfaces or {}).items())),
              ("moving image", moving_image), ("reference image", reference_image), ("landmarks", landmarks),
              ("reference landmarks", truth), *zip(("landmark pairs (moving)", "landmark pairs (reference)"),
                                                   pairs or (None, None))]
    images = on_root(comm, results_size, reference, moving, moving_image, surfaces, landmarks)
    settings, folder, start = registration_inputs(
        comm, opts, inputs, lambda state: images + mesh_results_size(state.n_nodes, state.n_tets, images=True,
                                                                      vtu=vtu))
    opts.check_used()
    if reference is None:
        raise InputError("-taoreg_moving_labels needs -taoreg_reference_labels", collective=True)
    check_output(comm, folder, images, restart=opts["restart"], quiet=opts["quiet"])
    save, resume, recorded_inputs = start()
    res = register_images(given, settings, meshing, comm=comm, log=log, on_phase_end=save, resume=resume)
    hint_after_solver_failure(log, res)
    provenance = run_provenance(comm, opts, recorded_inputs, (checkpoint.NAME,))
    written = comm.bcast(res.write(folder, report=report, render=stop_render(opts, res), console=recorded,
                                   vtu=vtu, image_format=image_format, provenance=provenance), root=0)
    log(f"taoreg: wrote {folder}/: {', '.join(n for n in written if n != 'summary.json')}, summary.json "
        f"({res.summary['time_s']:.1f} s in all)")
    return res


def landmark_pairs_option(text):
    """-taoreg_landmark_pairs MOVING,REFERENCE -> (moving file, reference file); None."""
    if text is None:
        return None
    files = [t.strip() for t in text.split(",") if t.strip()]
    if len(files) != 2:
        raise InputError(f"option -taoreg_landmark_pairs: '{text}' is not MOVING,REFERENCE (two landmark files)",
                         collective=True)
    return tuple(files)


def hint_after_solver_failure(log, res):
    if res.solver_failure:
        log(Alert(f"taoreg: the elasticity solver failed: see the options it names, {SOLVER_HINT}"))
