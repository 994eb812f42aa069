"""What `python -m taoreg` runs: a forward simulation, or a registration of a mesh to surfaces
or of label images.  Each mode reads its options into settings, checks that every option
given is used, calls the library, writes the results and prints where they are.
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
from ..fem.forward import ModelSettings, simulate
from ..inverse.settings import RegistrationSettings
from ..labels import label_text
from ..mesh.io import read_mesh
from ..mesh.labels import MeshingSettings
from ..parallel import on_root, print0
from . import checkpoint
from .console import recorded
from .options import printable

# The exit status of a registration whose map inverts elements (written, flagged invalid).
NOT_PHYSICAL = 4
# What to try when the elasticity solver fails.
SOLVER_HINT = "or try -options_file options/direct.opts"


def dispatch(comm, opts):
    """taoreg's command line: a registration, or one forward simulation (-taoreg_mode)."""
    if opts["mode"] == "forward":
        return run_forward(comm, opts)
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
            print(f"taoreg: {mesh.source}: {note}", flush=True)


def check_output(comm, folder, need_bytes=0):
    """Refuse, before any work, an output folder that is a file, cannot be made, is held by
    another run or lacks the space the results need (need_bytes, an estimate) (rank 0
    checks; nothing is made here, so that a run refused early leaves nothing behind)."""
    def check():
        path = os.path.abspath(folder)
        if os.path.exists(path) and not os.path.isdir(path):
            raise InputError(f"-taoreg_output {folder} is a file, not a folder")
        parent = path
        while not os.path.exists(parent):
            parent = os.path.dirname(parent)
        if not os.path.isdir(parent) or not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"-taoreg_output {folder}: cannot make or write into it ({parent} is "
                             f"{'not a folder' if not os.path.isdir(parent) else 'not writable'})")
        if os.path.isdir(path):
            output.lock_folder(path, create=False)  # refuse at once a folder another run is writing
        # os.access says yes to root everywhere: a file made and removed is the real test
        # (an immutable folder, /proc, a read-only mount)
        try:
            fd, probe = tempfile.mkstemp(prefix=".taoreg-probe-", dir=parent)
            os.close(fd)
            os.remove(probe)
        except OSError as exc:
            raise InputError(f"-taoreg_output {folder}: cannot make or write into it ({parent}: "
                             f"{exc.strerror or exc})") from None
        free = shutil.disk_usage(parent).free
        if need_bytes > free:
            raise InputError(f"-taoreg_output {folder}: the results need about {need_bytes / 2**20:.0f} MB, "
                             f"and {parent} has {free / 2**20:.0f} MB free")

    on_root(comm, check)


# Bytes per voxel of the image results, uncompressed (an upper bound).  Per reference voxel:
# the field and transform.h5 (3 float64 each), the Jacobian (float32), the warped labels
# (int32) and image (float64), the mask (uint8); per moving voxel: the inverse field and
# inverse_transform.h5, its mask.  And the rest (meshes, result.h5).
RESULT_BYTES_PER_VOXEL = {"reference": 65, "moving": 49}
RESULT_BYTES_BESIDES = 50 * 2**20


def results_size(reference_path, moving_path):
    """Rank 0: an upper bound of the bytes the image results take, from the label images'
    headers (0 when one cannot be read: reading it later says why)."""
    from ..imaging.io import header_size
    from ..quiet import captured_stderr

    total = RESULT_BYTES_BESIDES
    for which, path in (("reference", reference_path), ("moving", moving_path)):
        if path is None:
            continue
        try:
            with captured_stderr():  # ITK's readers complain on the console; reading it later says why
                size, _ = header_size(path)
        except RuntimeError:
            return 0
        total += int(np.prod(size, dtype=np.float64)) * RESULT_BYTES_PER_VOXEL[which]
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
    check_output(comm, folder)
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
        print(f"taoreg: {mesh.source}: {len(mesh.points)} nodes, {len(mesh.tets)} tetrahedra, regions {regions}; "
              f"{sim.fixed_nodes} fixed nodes; {comm.size} rank(s)", flush=True)
    sim.write(folder, console=recorded)
    if not quiet and comm.rank == 0:
        umax = sim.summary()["max_displacement_mm"]
        print(f"taoreg: solved in {sim.solve_s:.2f} s ({sim.iterations} iterations); max |u| = {umax:.4g} mm")
        print(f"taoreg: wrote {os.path.join(folder, 'forward.xdmf')} (+ .h5) and "
              f"{os.path.join(folder, 'summary.json')}", flush=True)
    return 0


def registration_inputs(comm, opts):
    """The settings, the checkpoint hook and the state to resume from of a registration."""
    settings = opts.settings(RegistrationSettings)
    folder, restart, changes = opts["output"], opts["restart"], opts["restart_changes"]
    resume = on_root(comm, resumable, restart, settings, changes) if restart else None
    return settings, folder, checkpoint.saver(comm, folder, settings), resume


def resumable(path, settings, accept_changes):
    """Rank 0: the checkpoint's state, refused when its run had other settings (unless
    accept_changes): resuming under other options would mix two registrations."""
    state = checkpoint.read(path)
    changed = checkpoint.changed_settings(state.settings, settings) if state.settings else []
    if changed and not accept_changes:
        shown = "; ".join(changed[:6]) + (f"; and {len(changed) - 6} more" if len(changed) > 6 else "")
        raise InputError(f"checkpoint {path} was written with other settings ({shown}); resume with the "
                         f"same options, or accept the changes with -taoreg_restart_changes")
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
    settings, folder, save, resume = registration_inputs(comm, opts)
    log, vtu = progress(comm, opts), opts["vtu"]
    opts.check_used()
    check_output(comm, folder)
    mesh = on_root(comm, read_mesh, path, key)
    reference = on_root(comm, lambda: {int(l): read_surface(p) for l, p in files.items()})
    if not opts["quiet"]:
        print_notes(comm, mesh)
    res = register_mesh(mesh, reference, settings, comm=comm, log=log, on_phase_end=save, resume=resume)
    hint_after_solver_failure(log, res)
    res.write(folder, render=stop_render(opts, res), console=recorded, vtu=vtu)
    log(f"taoreg: wrote {os.path.join(folder, 'result.h5')}, result.xdmf and summary.json "
        f"in {time.perf_counter() - res.started:.1f} s")
    return res


def run_image_registration(comm, opts):
    """Registration with label images: mesh, reference surfaces, registration, ITK field,
    warped images, carried landmarks, metrics and report."""
    from ..imaging.pipeline import register_images

    settings, folder, save, resume = registration_inputs(comm, opts)
    meshing = opts.settings(MeshingSettings)
    moving, reference = opts["moving_labels"], opts["reference_labels"]
    moving_image, landmarks, mesh = opts["moving_image"], opts["landmarks"], opts["moving_mesh"]
    truth = opts["reference_landmarks"]
    reference_image, pairs = opts["reference_image"], landmark_pairs_option(opts["landmark_pairs"])
    surfaces, report, outside, vtu = opts["reference_surfaces"], opts["report"], opts["outside_mesh"], opts["vtu"]
    key = opts["region_key"] if mesh is not None else None
    log = progress(comm, opts)
    opts.check_used()
    if reference is None:
        raise InputError("-taoreg_moving_labels needs -taoreg_reference_labels", collective=True)
    check_output(comm, folder, on_root(comm, results_size, reference, moving))
    res = register_images(moving, reference, settings, meshing=meshing, moving_image=moving_image,
                          landmarks=landmarks, moving_mesh=mesh, reference_surfaces=surfaces, region_key=key,
                          comm=comm, log=log, on_phase_end=save, resume=resume, outside_mesh=outside,
                          reference_landmarks=truth, reference_image=reference_image, landmark_pairs=pairs)
    hint_after_solver_failure(log, res)
    written = comm.bcast(res.write(folder, report=report, render=stop_render(opts, res), console=recorded,
                                   vtu=vtu), root=0)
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
