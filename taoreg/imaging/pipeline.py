"""From segmented images to results: label images in, mesh and reference surfaces made from
them, the registration, and what other tools read back out (an ITK displacement field,
warped images, carried landmarks, metrics, a report)."""
import time

import numpy as np

from .. import output
from ..errors import InputError
from ..fem import element
from ..inverse.register import Config, register, write_results
from ..inverse.surfaces import read_surface
from ..mesh.io import read_mesh
from ..parallel import on_root, print0
from . import fields, grid, io, landmarks, metrics


def choose_tissue(counts, organs, fixed, tissue_label):
    """The tissue label: given, or the most frequent label that is neither an organ nor fixed."""
    if tissue_label >= 0:
        return tissue_label
    rest = {l: c for l, c in counts.items() if l not in organs and l not in fixed}
    return max(rest, key=rest.get) if rest else 0


def load_inputs(cfg, opts):
    """Rank 0: read and check the images, make (or read) the mesh and the reference surfaces."""
    paths = {k: opts[k] for k in ("moving_labels", "reference_labels", "moving_image", "landmarks",
                                  "moving_mesh")}
    surface_files = opts["reference_surfaces"]
    organs_opt = opts["organs"]
    margin, size, facet = opts["margin"], opts["mesh_size"], opts["mesh_facet_distance"]
    if margin < 0 or size <= 0 or facet < 0:
        raise InputError("-taoreg_margin and -taoreg_mesh_facet_distance must be >= 0, -taoreg_mesh_size > 0")
    if not 0 <= opts["mesh_exude_bound"] <= 90:
        raise InputError("-taoreg_mesh_exude_bound must be between 0 and 90 (degrees)")
    if paths["reference_labels"] is None:
        raise InputError("-taoreg_moving_labels needs -taoreg_reference_labels")
    ml_img, ml = io.read_labels(paths["moving_labels"], "moving labels")
    rl_img, rl = io.read_labels(paths["reference_labels"], "reference labels")
    if not grid.overlap(ml_img, rl_img):
        raise InputError(f"the images {paths['moving_labels']} and {paths['reference_labels']} do not overlap "
                         f"in physical space (check their origin and direction)")
    mcount = dict(zip(*np.unique(ml, return_counts=True)))
    rcount = dict(zip(*np.unique(rl, return_counts=True)))
    fixed = tuple(cfg.fixed_labels)
    if organs_opt is None:
        tissue = choose_tissue({int(k): int(v) for k, v in mcount.items() if k != 0}, (), fixed, cfg.tissue_label)
        organs = sorted(int(l) for l in set(mcount) | set(rcount) if l not in (0, tissue) and l not in fixed)
    else:
        organs = sorted(organs_opt)
        tissue = choose_tissue({int(k): int(v) for k, v in mcount.items()}, organs, fixed, cfg.tissue_label)
    if not organs:
        raise InputError(f"no organ: {paths['moving_labels']} has no label besides the tissue and the fixed ones")
    for organ in organs:
        for count, path in ((mcount, paths["moving_labels"]), (rcount, paths["reference_labels"])):
            if count.get(organ, 0) == 0:
                raise InputError(f"organ label {organ} is missing from {path} (or empty)")
    moving_image = io.read_image(paths["moving_image"], "moving image") if paths["moving_image"] else None
    marks, mark_rows = (landmarks.read_landmarks(paths["landmarks"]) if paths["landmarks"] else (None, None))
    if paths["moving_mesh"]:
        mesh = read_mesh(paths["moving_mesh"], opts["region_key"])
    else:
        from ..mesh.labels import mesh_from_labels

        mesh = mesh_from_labels(ml_img, organs, tissue, margin_mm=margin, size_mm=size,
                                facet_distance_mm=facet or None, extra_labels=fixed,
                                exude_bound=opts["mesh_exude_bound"])
    from ..mesh.quality import quality

    if surface_files:
        reference = {int(l): read_surface(p) for l, p in surface_files.items()}
    else:
        from .refsurface import surfaces_from_labels

        reference = surfaces_from_labels(rl_img, organs)
    missing = sorted(set(organs) - set(reference))
    if missing:
        raise InputError(f"-taoreg_reference_surfaces has no surface for organ(s) {missing}")
    return dict(mesh=mesh, reference={l: reference[l] for l in organs}, organs=organs, tissue=tissue,
                ml_img=ml_img, rl_img=rl_img, moving_image=moving_image, landmarks=marks,
                landmark_rows=mark_rows, quality=quality(mesh), made_mesh=not paths["moving_mesh"])


def element_jacobians(points, tets, U):
    """det(I + grad u) of each tetrahedron of the FE map x -> x + u(x)."""
    G, _ = element.shape_gradients(points[tets])
    grad = np.einsum("eai,eaj->eij", U[tets], G)
    grad[:, [0, 1, 2], [0, 1, 2]] += 1.0
    return np.linalg.det(grad)


def organ_metrics(organs, before, after, reference):
    """Dice and symmetric surface distances per organ, before (moving labels) and after (warped)."""
    out = {}
    for organ in organs:
        b = metrics.surface_distances(before, reference, organ)
        a = metrics.surface_distances(after, reference, organ)
        out[str(organ)] = dict(
            dice_before=metrics.dice(before, reference, organ), dice_after=metrics.dice(after, reference, organ),
            surface_mean_mm_before=b["mean"], surface_rms_mm_before=b["rms"], surface_p95_mm_before=b["p95"],
            surface_mean_mm_after=a["mean"], surface_rms_mm_after=a["rms"], surface_p95_mm_after=a["p95"])
    return out


def run_images(comm, opts):
    """Registration mode with label images (collective)."""
    import SimpleITK as sitk

    t0 = time.perf_counter()
    cfg = Config.from_options(opts)
    want_report = opts["report"]
    t = time.perf_counter()
    # the mesh, images and surfaces stay on rank 0; the other ranks only need the roles
    inputs = on_root(comm, load_inputs, cfg, opts) or {}
    data = comm.bcast({k: inputs[k] for k in ("organs", "tissue", "quality", "made_mesh")}
                      if comm.rank == 0 else None, root=0)
    opts.check_used()
    cfg.tissue_label = data["tissue"]
    names = cfg.label_names
    log = (lambda s: None) if cfg.quiet else (lambda s: print0(comm, s))
    q = data["quality"]
    log(f"taoreg: {'meshed the moving labels' if data['made_mesh'] else 'read the moving mesh'}: "
        f"{q['tetrahedra']} tetrahedra, {q['nodes']} nodes, min dihedral angle {q['min_dihedral_deg']:.1f} deg, "
        f"{q['slivers']} slivers (< {q['sliver_threshold_deg']:g} deg), {q['inverted']} inverted "
        f"({time.perf_counter() - t:.1f} s)")
    t_input = time.perf_counter() - t
    res = register(comm, cfg, inputs.get("mesh"), inputs.get("reference"), log=log)
    if comm.rank == 0:
        t = time.perf_counter()
        mesh, U = inputs["mesh"], res.U
        ml_img, rl_img = inputs["ml_img"], inputs["rl_img"]
        field, inside = fields.displacement_field(rl_img, mesh.points, mesh.tets, U)
        warped_labels = fields.warp(ml_img, field, "nearest")
        on_ref = sitk.Resample(ml_img, rl_img, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
        per_organ = organ_metrics(data["organs"], on_ref, warped_labels, rl_img)
        dets = element_jacobians(mesh.points, mesh.tets, U)
        summary = res.summary
        summary.update(
            organs=per_organ, organ_labels=data["organs"],
            map=dict(min_jacobian=float(dets.min()), inverted_elements=int(np.sum(dets <= 0)),
                     reference_voxels_inside_mesh=inside,
                     outside_mesh="identity (zero displacement) for reference voxels outside the deformed mesh"),
            mesh_quality=q, timing=dict(summary["timing"], input_and_meshing_s=t_input))
        with output.Staging(cfg.output) as st:
            write_results(st, mesh, res)
            io.write_image(field, st.path("displacement.nii.gz"))
            io.write_image(warped_labels, st.path("warped_labels.nii.gz"))
            output.write_result(st.path("moving_mesh.h5"), st.path("moving_mesh.xdmf"), mesh.points,
                                mesh.tets, cell_data={"region": mesh.regions})
            warped_image = None
            if inputs["moving_image"] is not None:
                warped_image = fields.warp(inputs["moving_image"], field, "linear", default=-1000)
                io.write_image(warped_image, st.path("warped_image.nii.gz"))
            if inputs["landmarks"] is not None:
                moved, outside = fields.transport_points(inputs["landmarks"], mesh.points, mesh.tets, U)
                rows = inputs["landmark_rows"] or [{}] * len(moved)
                names_col = [r.get("name") for r in rows] if any("name" in r for r in rows) else None
                landmarks.write_landmarks(st.path("landmarks.csv"), moved, names_col)
                summary["landmarks_outside_mesh"] = int(outside.sum())
            if want_report:
                from .report import write_report

                shown = inputs["moving_image"] if inputs["moving_image"] is not None else ml_img
                after = warped_image if warped_image is not None else warped_labels
                write_report(st.path("report.png"), sitk.Resample(shown, rl_img, sitk.Transform()), after,
                             rl_img, on_ref, warped_labels, _prostate(data["organs"], names), data["organs"],
                             res.optimizer.history, names)
            summary["timing"]["output_s"] = time.perf_counter() - t
            summary["time_s"] = time.perf_counter() - t0
            output.write_json(st.path("summary.json"), summary)
        if not cfg.quiet:
            for organ, m in per_organ.items():
                label = names.get(int(organ), organ)
                print(f"taoreg: {label}: Dice {m['dice_before']:.3f} -> {m['dice_after']:.3f}, mean surface "
                      f"distance {m['surface_mean_mm_before']:.2f} -> {m['surface_mean_mm_after']:.2f} mm")
            print(f"taoreg: map: min det(I + grad u) {dets.min():.3f}, {int(np.sum(dets <= 0))} inverted elements")
            print(f"taoreg: wrote {cfg.output}/: displacement.nii.gz, warped_labels.nii.gz"
                  f"{', warped_image.nii.gz' if warped_image is not None else ''}"
                  f"{', landmarks.csv' if inputs['landmarks'] is not None else ''}, result.h5, result.xdmf, "
                  f"moving_mesh.xdmf, {'report.png, ' if want_report else ''}summary.json "
                  f"({summary['time_s']:.1f} s in all)", flush=True)
    comm.Barrier()
    return res


def _prostate(organs, names):
    for organ in organs:
        if names.get(organ, "").lower() == "prostate":
            return organ
    return organs[0]
