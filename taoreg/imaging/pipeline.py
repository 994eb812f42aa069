"""From segmented images to results: the registration of label images, the library call.

register_images() reads and checks its RegistrationInputs (taoreg.imaging.inputs: the label
images, and the optional intensity images and landmarks), meshes the moving labels (or takes
a given mesh), makes the reference surfaces from the reference labels (or takes given ones),
registers the mesh to them (taoreg.inverse.register_mesh), and computes what other tools read back: the ITK
displacement field, the warped images, the carried landmarks and the metrics.  It writes
nothing; ImageRegistration.write does.  Collective: rank 0 reads, meshes and resamples, every
rank takes part in the registration.
"""
import os
import time
from dataclasses import dataclass, fields, replace

import numpy as np
import SimpleITK as sitk

from .. import grid
from ..errors import Alert, InputError
from ..inverse.dataterms import ImageData
from ..inverse.image import Volume
from ..inverse.register import kept_log, register_mesh
from ..inverse.roles import check_force_labels, largest_label
from ..inverse.settings import RegistrationSettings
from ..inverse.surfaces import surface_input
from ..labels import label_name
from ..mesh.io import read_mesh
from ..mesh.labels import MeshingSettings, mesh_from_labels
from ..mesh.quality import quality
from ..mesh.tetmesh import TetMesh
from ..parallel import bcast_on_root, on_root, stage_end, world
from . import fields as maps
from . import checks, io, landmarks, metrics
from .refsurface import surfaces_from_labels
from .inputs import RegistrationInputs
from .result import IMAGE_FORMATS, OUTSIDE_SAYS, ImageRegistration


@dataclass
class PreparedInputs:
    """What read_inputs read, checked and made of the RegistrationInputs (rank 0): the images,
    the points, the mesh and the reference surfaces, the organs and the tissue."""

    moving_labels: object
    reference_labels: object
    moving_image: object
    landmarks: np.ndarray
    landmark_rows: list
    landmark_format: str
    reference_landmarks: np.ndarray
    mesh: TetMesh
    images: object  # taoreg.inverse.dataterms.ImageData of an image term, or None
    landmark_pairs: tuple  # (moving, reference) points of a landmark-pair term, or None
    reference_surfaces: dict
    organs: list
    tissue: int
    made_mesh: bool
    quality: dict
    warnings: tuple = ()  # lines the console shows as WARNING (checks.check_moving_image)


def register_images(inputs, settings=None, meshing=None, *, comm=None, log=None, on_phase_end=None, resume=None,
                    **changes):
    """Register the moving label image to the reference one.

    inputs: RegistrationInputs (taoreg.imaging.inputs), on every rank: the label images, and
    the optional intensity images, landmarks, landmark pairs, moving mesh, reference surfaces
    and what the fields hold beyond the mesh (the images, points, mesh and surfaces are read
    on rank 0: the other ranks may leave them None).  settings: RegistrationSettings;
    meshing: MeshingSettings; `changes` set fields of either by name (e.g. fixed_labels=(5,),
    size_mm=3.0).  log, on_phase_end, resume: as for register_mesh.  Returns an
    ImageRegistration.
    """
    started = time.perf_counter()
    if not isinstance(inputs, RegistrationInputs):
        raise InputError(f"`inputs` must be a RegistrationInputs (got {type(inputs).__name__}); "
                         f"taoreg.register takes the label images themselves", collective=True)
    settings, meshing = split_changes(settings or RegistrationSettings(), meshing or MeshingSettings(), changes)
    comm = world() if comm is None else comm
    log, _ = kept_log(comm, log)  # register_mesh keeps its lines with these
    t = time.perf_counter()
    # the mesh, images and surfaces stay on rank 0; the other ranks only need the roles
    prepared = on_root(comm, read_inputs, inputs, settings, meshing)
    organs, tissue, q, made, warnings = comm.bcast(
        (prepared.organs, prepared.tissue, prepared.quality, prepared.made_mesh, prepared.warnings)
        if comm.rank == 0 else None, root=0)
    for warning in warnings:
        log(Alert(f"taoreg: WARNING: {warning}"))
    if made and comm.rank == 0:  # what meshing changed: sizes grown for max_tets, a grading that failed
        for note in prepared.mesh.notes[:-1]:  # the last is the summary below
            log(f"taoreg: meshing: {note}")
    log(f"taoreg: {'meshed the moving labels' if made else 'read the moving mesh'}: "
        f"{q['tetrahedra']} tetrahedra, {q['nodes']} nodes, min dihedral angle {q['min_dihedral_deg']:.1f} deg, "
        f"{q['slivers']} slivers (< {q['sliver_threshold_deg']:g} deg), {q['inverted']} inverted "
        f"({time.perf_counter() - t:.1f} s)")
    stages = {}
    stage_end(stages, "input_and_meshing", t)
    if settings.contour_uncertainty is None:  # half a voxel of the reference segmentation
        sigma = comm.bcast(0.5 * min(prepared.reference_labels.GetSpacing()) if comm.rank == 0 else None, root=0)
        settings = settings.replace(contour_uncertainty=sigma)
    settings = settings.replace(tissue_label=tissue, organs=tuple(organs))
    reg = register_mesh(prepared.mesh if prepared else None, prepared.reference_surfaces if prepared else None,
                        settings, comm=comm, log=log, on_phase_end=on_phase_end, resume=resume,
                        images=prepared.images if prepared else None,
                        landmark_pairs=prepared.landmark_pairs if prepared else None)
    t = time.perf_counter()
    images, where = on_root(comm, resample, prepared, reg.displacement, inputs.outside_mesh,
                            inputs.default_value) or ({}, None)
    stage_end(stages, "resampling", t)
    result = ImageRegistration(**{**vars(reg), "started": started}, organs=tuple(organs),
                               csv_coordinates=inputs.csv_coordinates, outside_mesh=inputs.outside_mesh, **images)
    summary = result.summary
    peaks = stages.pop("peak_rss_mb")  # the stages in their order: inputs, the registration's, resampling
    peaks = dict(input_and_meshing=peaks["input_and_meshing"], **summary["timing"].get("peak_rss_mb", {}),
                 resampling=peaks["resampling"])
    summary["timing"] = dict(summary["timing"], **stages, peak_rss_mb=peaks)
    summary.update(bcast_on_root(comm, image_summary, result, where, q))
    log_outcome(log, summary, settings.label_names)
    return result


def split_changes(settings, meshing, changes):
    """Apply changes by name to the registration or the meshing settings."""
    mesh_fields = {f.name for f in fields(MeshingSettings)}
    meshing = replace(meshing, **{k: v for k, v in changes.items() if k in mesh_fields})
    return settings.replace(**{k: v for k, v in changes.items() if k not in mesh_fields}), meshing


def read_inputs(inputs, settings, meshing):
    """Rank 0: read and check the RegistrationInputs' images and points, choose the organs and
    the tissue, make (or read) the mesh and the reference surfaces; a PreparedInputs."""
    moving_labels, reference_labels = inputs.moving_labels, inputs.reference_labels
    moving_image, moving_mesh, reference_surfaces = inputs.moving_image, inputs.moving_mesh, inputs.reference_surfaces
    series = inputs.dicom_series
    ml_img, ml = io.labels_input(moving_labels, "moving labels", series)
    rl_img, rl = io.labels_input(reference_labels, "reference labels", series)
    if not grid.overlap(ml_img, rl_img):
        raise InputError(f"the images {_name(moving_labels, 'moving')} and {_name(reference_labels, 'reference')} "
                         f"do not overlap in physical space (check their origin and direction)")
    organs, tissue = organs_and_tissue(ml, rl, settings, moving_labels, reference_labels, ml_img.GetSpacing())
    check_force_labels(settings.force_labels, tissue, settings.model.fixed_labels, settings.label_names)
    image = io.image_input(moving_image, "moving image", series) if moving_image is not None else None
    cover = image is not None and checks.check_moving_image(image, ml_img, _image_name(moving_image, "moving"),
                                                            _labels_name(moving_labels, "moving"))
    images = image_pair(image, inputs.reference_image, settings.image_smoothing,
                        (_image_name(moving_image, "moving"), _image_name(inputs.reference_image, "reference")), series)
    system = inputs.csv_coordinates
    pairs = landmark_pairs_input(inputs.landmark_pairs, system)
    points, rows, fmt = landmarks_input(inputs.landmarks, system)
    truth = reference_landmarks_input(inputs.reference_landmarks, points, system)
    if moving_mesh is None:
        source = "the moving label image" if isinstance(moving_labels, sitk.Image) else f"moving labels image {moving_labels}"
        # the regions the mesh will have, so that a per-label setting naming none of them is
        # refused before the meshing, not after it (register_mesh checks the mesh's own)
        present = set(np.unique(ml).tolist())
        regions = set(organs) | {tissue} | {l for l in settings.model.fixed_labels if l in present}
        settings.check_regions(sorted(regions), f"of {source}")
        mesh = mesh_from_labels(ml_img, organs, tissue, meshing, extra_labels=settings.model.fixed_labels,
                                source=source)
    elif isinstance(moving_mesh, TetMesh):
        mesh = moving_mesh
    else:
        key = inputs.region_key
        mesh = read_mesh(moving_mesh) if key is None else read_mesh(moving_mesh, key)
    if reference_surfaces:
        reference = {int(l): surface_input(s) for l, s in reference_surfaces.items()}
    else:
        reference = surfaces_from_labels(rl_img, organs)
    missing = sorted(set(organs) - set(reference))
    if missing:
        raise InputError(f"`reference_surfaces` has no surface for organ(s) {missing}")
    return PreparedInputs(ml_img, rl_img, image, points, rows, fmt, truth, mesh, images, pairs,
                          {l: reference[l] for l in organs}, organs, tissue, moving_mesh is None, quality(mesh),
                          (cover,) if cover else ())


def organs_and_tissue(ml, rl, settings, moving_labels, reference_labels, spacing=None):
    """The organs (given, or every label but 0, the tissue and the fixed ones) and the tissue
    (given, or the most frequent label of the moving image that is neither; label 0 when
    that would leave no organ, as in a mask of 0 and 1), checked to be in both images.
    Voxels of label 0 are always meshed as tissue.  An automatic tissue is refused where
    label 0 looks like the body (checks.check_automatic_tissue; spacing: the moving labels',
    (x, y, z) mm)."""
    mcount = {int(k): int(v) for k, v in zip(*np.unique(ml, return_counts=True))}
    rcount = {int(k): int(v) for k, v in zip(*np.unique(rl, return_counts=True))}
    fixed = set(settings.model.fixed_labels)
    given = settings.tissue_label
    if settings.organs is None:
        counts = {k: v for k, v in mcount.items() if k != 0 and k not in fixed}
        tissue = given
        if tissue is None:
            tissue = 0 if len(counts) == 1 and 0 in mcount else largest_label(counts, exclude=fixed)
        organs = sorted(l for l in set(mcount) | set(rcount) if l not in (0, tissue) and l not in fixed)
    else:
        organs = sorted(settings.organs)
        rest = {k: v for k, v in mcount.items() if k not in organs and k not in fixed}
        tissue = given
        if tissue is None:  # as above: label 0 only when it is the only candidate
            tissue = largest_label({k: v for k, v in rest.items() if k != 0}) if set(rest) - {0} else \
                (0 if 0 in rest else None)
    if not organs:
        raise InputError(f"no organ: {_name(moving_labels, 'moving')} has no label besides the tissue and the "
                         f"fixed ones")
    if given is None:
        checks.check_automatic_tissue(ml, spacing, organs, tissue, mcount, _name(moving_labels, "moving"),
                                      settings.label_names)
    for organ in organs:
        for count, image, which in ((mcount, moving_labels, "moving"), (rcount, reference_labels, "reference")):
            if count.get(organ, 0) == 0:
                raise InputError(f"organ label {organ} is missing from {_name(image, which)} (or empty)")
    return organs, tissue


def _name(image, which):
    """How messages name an input image: its file, or "the moving label image"."""
    return f"the {which} label image" if isinstance(image, sitk.Image) else image


def _labels_name(image, which):
    """How messages name a label image: "moving labels FILE", or "the moving label image"."""
    return f"the {which} label image" if isinstance(image, sitk.Image) else f"{which} labels {os.fsdecode(image)}"


def _image_name(image, which):
    """How messages name an intensity image: "moving image FILE", or "the moving image"."""
    return f"the {which} image" if image is None or isinstance(image, sitk.Image) else \
        f"{which} image {os.fsdecode(image)}"


def landmarks_input(points, system="LPS"):
    """(points (k, 3), rows of their other columns, format) from a landmark file (any of
    landmarks.FORMATS; a CSV file's coordinates in system, LPS or RAS) or an array (LPS,
    format "csv"); (None, None, None)."""
    if points is None:
        return None, None, None
    if isinstance(points, (str, bytes)) or hasattr(points, "__fspath__"):
        path = os.fsdecode(points)
        return (*landmarks.read_landmarks(path, system), landmarks.landmark_format(path))
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p, [{} for _ in p], "csv"


def image_pair(moving, reference, smoothing_mm, names=("the moving image", "the reference image"), series=()):
    """The ImageData of an image term: both intensity images smoothed alike (Gaussian sigma
    smoothing_mm), as Volumes; None without a reference image.  names: how messages call
    them (their files); series: as for io.image_input."""
    if reference is None:
        return None
    if moving is None:
        raise InputError("`reference_image` (the image term) needs `moving_image`, the moving intensities")
    reference = io.image_input(reference, "reference image", series)
    for img, what in zip((moving, reference), names):
        grid.check_image(img, what, scalar=True)
    return ImageData(volume(moving, smoothing_mm, names[0]), volume(reference, smoothing_mm, names[1]))


def volume(image, smoothing_mm=0.0, what="the image"):
    """A SimpleITK image as a taoreg.inverse.image.Volume (float64, indexed [x, y, z]),
    smoothed by a Gaussian of sigma smoothing_mm (physical units; 0: as it is); what: how
    messages call it."""
    if min(image.GetSize()) < 2:
        raise InputError(f"the image term needs images of at least 2 voxels along each axis: {what} has "
                         f"{image.GetSize()}")
    img = sitk.Cast(image, sitk.sitkFloat64)
    if smoothing_mm > 0:
        img = sitk.SmoothingRecursiveGaussian(img, float(smoothing_mm))
    origin, A, _ = grid.geometry(img)
    return Volume(sitk.GetArrayViewFromImage(img).transpose(2, 1, 0), origin, A)


def landmark_pairs_input(pairs, system="LPS"):
    """(moving, reference) points (k, 3) each of a pair of landmark files or arrays, checked
    to pair (the same count); None."""
    if pairs is None:
        return None
    if len(pairs) != 2:
        raise InputError("`landmark_pairs` takes two landmark files, the moving and the reference points: "
                         "MOVING,REFERENCE")
    moving, reference = (landmarks_input(p, system)[0] for p in pairs)
    if len(moving) != len(reference):
        raise InputError(f"landmark pairs: {pairs[0]} has {len(moving)} points but {pairs[1]} has {len(reference)}: "
                         f"they pair in order")
    return moving, reference


def reference_landmarks_input(truth, points, system="LPS"):
    """The reference landmarks, checked against the moving ones (same count); None."""
    if truth is None:
        return None
    if points is None:
        raise InputError("`reference_landmarks` needs `landmarks` (the same points in the moving image)")
    p, _, _ = landmarks_input(truth, system)
    if len(p) != len(points):
        where = f"landmark file {truth}" if isinstance(truth, (str, bytes)) or hasattr(truth, "__fspath__") \
            else "`reference_landmarks`"
        raise InputError(f"{where} has {len(p)} points, but `landmarks` has {len(points)}: they pair in order")
    return p


def resample(prepared, U, outside, default_value=None):
    """Rank 0: the displacement field on the reference grid and its inverse on the moving
    grid (filled beyond the mesh as `outside` says, with the masks of the voxels the mesh
    covers), the warped labels and image (default_value where the map leaves the moving
    image, None: its minimum), the moving labels on the reference grid, and the carried
    landmarks; and where the map reached: the fraction of reference voxels inside the
    deformed mesh, the landmarks outside the mesh, the warped image's fill value."""
    mesh, ml_img, rl_img = prepared.mesh, prepared.moving_labels, prepared.reference_labels
    field, inside, mask = maps.displacement_field(rl_img, mesh.points, mesh.tets, U, outside=outside)
    inverse, _, inverse_mask = maps.inverse_displacement_field(ml_img, mesh.points, mesh.tets, U, outside=outside)
    out = dict(field=field, field_mask=mask, inverse_field=inverse, inverse_field_mask=inverse_mask,
               warped_labels=maps.warp(ml_img, field, "nearest"),
               moving_on_reference=sitk.Resample(ml_img, rl_img, sitk.Transform(), sitk.sitkNearestNeighbor, 0),
               moving_labels=ml_img, reference_labels=rl_img, moving_image=prepared.moving_image,
               reference_surfaces=prepared.reference_surfaces)
    where = dict(inside=inside, outside=outside)
    if prepared.moving_image is not None:
        where["fill"] = maps.fill_value(prepared.moving_image, default_value)
        out["warped_image"] = maps.warp(prepared.moving_image, field, "linear", default=where["fill"])
    if prepared.landmarks is not None:
        out["landmarks"], where["landmarks_outside"] = maps.transport_points(prepared.landmarks, mesh.points,
                                                                             mesh.tets, U)
        out.update(landmarks_moving=prepared.landmarks, landmark_rows=prepared.landmark_rows,
                   landmark_format=prepared.landmark_format, landmarks_inside=~where["landmarks_outside"],
                   landmarks_reference=prepared.reference_landmarks)
    return out, where


def image_summary(result, where, mesh_quality):
    """Rank 0: the summary's entries of the images: per-organ overlaps, the map's quality."""
    s = result.summary
    out = dict(organs=metrics.organ_overlaps(result.organs, result.moving_on_reference, result.warped_labels,
                                             result.reference_labels),
               organ_labels=list(result.organs),
               map=dict(min_jacobian=s["min_jacobian"], inverted_elements=s["inverted_elements"],
                        reference_voxels_inside_mesh=where["inside"],
                        outside_mesh=OUTSIDE_SAYS[where["outside"]].format(format=IMAGE_FORMATS[0])),
               mesh_quality=mesh_quality)
    if "fill" in where:
        out["map"]["warped_image_default_value"] = where["fill"]
    if "landmarks_outside" in where:
        out["landmarks_outside_mesh"] = int(where["landmarks_outside"].sum())
    if result.landmarks_reference is not None:
        out["landmark_error_mm"] = metrics.point_error_summary(result.landmarks_moving, result.landmarks,
                                                               result.landmarks_reference)
    return out


def log_outcome(log, summary, names):
    """The per-organ overlaps and the map's quality, as progress lines."""
    for organ, m in summary["organs"].items():
        log(f"taoreg: {label_name(int(organ), names)}: Dice {m['dice_before']:.3f} -> {m['dice_after']:.3f}, "
            f"mean surface distance {m['surface_mean_mm_before']:.2f} -> {m['surface_mean_mm_after']:.2f} mm")
    log(f"taoreg: map: min det(I + grad u) {summary['map']['min_jacobian']:.3f}, "
        f"{summary['map']['inverted_elements']} inverted elements")
    if "landmark_error_mm" in summary:
        e = summary["landmark_error_mm"]
        log(f"taoreg: landmark error ({e['count']} reference landmarks): mean {e['before']['mean']:.2f} -> "
            f"{e['after']['mean']:.2f} mm, max {e['before']['max']:.2f} -> {e['after']['max']:.2f} mm")
    if summary.get("landmarks_outside_mesh"):
        log(Alert(f"taoreg: WARNING: {summary['landmarks_outside_mesh']} landmark(s) lie outside the mesh and "
                  f"were not moved (landmarks.csv keeps them where they were; see summary.json "
                  f"landmarks_outside_mesh)"))
