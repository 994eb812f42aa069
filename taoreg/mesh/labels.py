"""Tetrahedral meshes of segmented label images, with CGAL (through pygalmesh).

mesh_from_labels meshes the whole image by default, so that the mesh's free outer boundary is
the image's (the body's) edge, or a box around the organs: the region of interest (ROI) is
the bounding box of the requested labels grown by a margin.  Inside it every voxel belongs to
a region: a requested organ keeps its label, everything else (label 0 and labels not
asked for) becomes the tissue label.  CGAL's labelled-image domain makes one mesh whose
faces conform to every boundary between two labels, so organs that touch share their
interface faces and the mesh can be simulated as one body.

Coordinates: CGAL meshes the image in its own frame, voxel (i, j, k) at (i vx, j vy, k vz)
(voxel centres, tested); this module maps them to ITK's physical frame (LPS, mm),
physical = origin + direction @ (spacing * index).  CGAL runs in the mesher's child process
(cgal.py, its task there); the mesh's size is bounded before and after it runs (bound.py).
Rank 0 (meshing happens there).
"""
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from ..errors import InputError
from ..grid import (
    bounding_box,
    direction_matrix,
    label_array_xyz,
    physical_points,
)
from ..labels import check_label, check_labels
from .bound import MAX_TETS_MARGIN, MAX_TETS_TRIES, label_geometry, within_reach
from .mesher import Mesher, MesherError
from .tetmesh import TET_FACES, TetMesh, make_mesh, signed_volumes

# CGAL's exuder works until every tetrahedron's smallest dihedral angle is above this
# bound (degrees).  Without a bound (0) it goes on improving every vertex's star for as
# long as it can, which took ten times as long for the same smallest angle (README).
EXUDE_BOUND = 30.0

# The graded mesh (grading.py): the tissue's and fixed regions' largest tetrahedron by
# default, in units of size_mm; the band around the organs (mm) kept at the organs' element
# size, and the growth of the edge length (mm per mm) beyond it.  Chosen on the phantoms
# against the uniform mesh (README, "The graded mesh").
TISSUE_GRADING = 3.0
GRADING_BAND_MM = 8.0
GRADING_RATE = 0.3

# Components of the mesh (connected through shared faces) with fewer tetrahedra than this
# fraction of the largest are debris of the meshing (e.g. a voxel island the mesher only
# partly resolved): they would float free and make K singular, so they are dropped.
TINY_COMPONENT = 0.01


@dataclass(frozen=True)
class MeshingSettings:
    """How a label image is meshed.

    margin_mm: how far the meshed box extends beyond the organs' bounding box (clipped to
    the image; None: the whole image); size_mm: the largest circumradius of a tetrahedron
    (of the organs, in a graded mesh) and of a surface Delaunay ball; tissue_size_mm: the
    largest circumradius of a tetrahedron of the tissue and the fixed regions (None:
    TISSUE_GRADING * size_mm; size_mm: a uniform mesh, CGAL's alone): they grow to it with the
    distance from the organs, beyond grading_band_mm, by grading_rate mm of edge per mm
    (grading.py), where a coarser mesh only carries the organs' loads to the boundary;
    max_tets: the most tetrahedra the mesh may have (0: no bound): a larger mesh is made
    again with all sizes grown, so that an image of any size gets a mesh its solver can
    handle; facet_distance_mm: how far a surface facet may stray from the label boundary
    (None or 0: half the smallest voxel spacing); exude_bound: the smallest dihedral angle
    (degrees) CGAL's sliver exuder aims at (0: improve for as long as it can, slower);
    min_facet_angle (degrees, <= 30) and max_radius_edge_ratio (>= 2): CGAL's shape
    criteria; seed: CGAL's random seed (the same input and settings give the same mesh).
    """

    margin_mm: float = None
    size_mm: float = 4.0
    tissue_size_mm: float = None
    grading_band_mm: float = GRADING_BAND_MM
    grading_rate: float = GRADING_RATE
    max_tets: int = 250000
    facet_distance_mm: float = None
    exude_bound: float = EXUDE_BOUND
    min_facet_angle: float = 25.0
    max_radius_edge_ratio: float = 3.0
    seed: int = 0

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        if self.margin_mm is not None:
            set_("margin_mm", _number(self.margin_mm, "margin_mm", positive=False))
        set_("size_mm", _number(self.size_mm, "size_mm"))
        if self.tissue_size_mm is not None:
            set_("tissue_size_mm", _number(self.tissue_size_mm, "tissue_size_mm"))
        set_("grading_band_mm", _number(self.grading_band_mm, "grading_band_mm", positive=False))
        set_("grading_rate", _number(self.grading_rate, "grading_rate"))
        max_tets = _number(self.max_tets, "max_tets", positive=False)
        if max_tets != int(max_tets):
            raise InputError(f"`max_tets` must be a whole number (got {self.max_tets!r})", collective=True)
        set_("max_tets", int(max_tets))
        seed = _number(self.seed, "seed", positive=False)
        if seed != int(seed):
            raise InputError(f"`seed` must be a whole number (got {self.seed!r})", collective=True)
        set_("seed", int(seed))
        if self.facet_distance_mm is not None:  # 0 (or None): from the voxel spacing
            set_("facet_distance_mm", _number(self.facet_distance_mm, "facet_distance_mm", positive=False) or None)
        set_("min_facet_angle", _number(self.min_facet_angle, "min_facet_angle"))
        set_("max_radius_edge_ratio", _number(self.max_radius_edge_ratio, "max_radius_edge_ratio"))
        set_("exude_bound", _number(self.exude_bound, "exude_bound", positive=False))
        if self.exude_bound > 90:
            raise InputError("`exude_bound` must be between 0 and 90 degrees", collective=True)
        if self.min_facet_angle > 30 or self.max_radius_edge_ratio < 2:
            # CGAL's refinement is only guaranteed to terminate within these bounds.
            raise InputError("`min_facet_angle` must be at most 30 degrees and `max_radius_edge_ratio` at "
                             "least 2", collective=True)

    def tissue_size(self):
        """The tissue's and the fixed regions' largest circumradius (mm); size_mm: a uniform mesh."""
        return self.tissue_size_mm if self.tissue_size_mm is not None else TISSUE_GRADING * self.size_mm

    def grown(self, factor, spacing):
        """These settings with every size (organs, tissue, the facet distance on images of
        this spacing) times factor."""
        return replace(self, size_mm=self.size_mm * factor, tissue_size_mm=self.tissue_size() * factor,
                       facet_distance_mm=self.facet_distance(spacing) * factor)

    def facet_distance(self, spacing):
        """The facet distance (mm) for an image of this voxel spacing."""
        return self.facet_distance_mm or 0.5 * float(np.min(spacing))


@dataclass
class LabelMesh(TetMesh):
    """A TetMesh made from a label image: also the inclusive voxel-index bounds (lo, hi),
    (x, y, z), of the region of interest it fills, and how many tetrahedra CGAL produced with
    non-positive volume (before any reorientation; quality() reports it)."""

    roi: tuple = None
    inverted_by_mesher: int = 0


def mesh_from_labels(label_image, labels, tissue_label, settings=None, extra_labels=(), source="label image",
                     **changes):
    """A conforming multi-material tetrahedral mesh of the organs `labels` and the tissue around them.

    label_image: SimpleITK integer image.  labels: the organ labels to mesh (positive ints).
    tissue_label: region id given to every other voxel inside the ROI (0 included: label 0
    is tissue wherever it is not the tissue's own label).  settings:
    MeshingSettings, with `changes` applied by name (e.g. size_mm=3.0).  extra_labels: labels
    kept as regions of their own where they occur inside the ROI (bone), without enlarging
    the ROI and without being required.  source: the image in messages (its file's name).
    CGAL and gmsh run in a child process (mesher.py): interruptible, and bounded in memory.

    Returns a LabelMesh in physical coordinates (mm) with positively oriented tetrahedra and
    regions = image labels, nodes sorted by coordinates.
    """
    import SimpleITK as sitk  # here: its libraries cost every process that loads them tens of MB

    settings = replace(settings or MeshingSettings(), **changes)
    if not isinstance(label_image, sitk.Image):
        raise InputError(f"mesh_from_labels: label_image must be a SimpleITK image, not {type(label_image).__name__}")
    if label_image.GetDimension() != 3 or label_image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError("mesh_from_labels: the label image must be a 3-D scalar image")
    organs = check_labels(labels, "mesh_from_labels")
    tissue = check_label(tissue_label, "tissue_label", zero=True)
    spacing = np.array(label_image.GetSpacing(), dtype=np.float64)
    arr = label_array_xyz(label_image)
    missing = [lab for lab, here in _present(arr, organs).items() if not here]
    if missing:
        raise InputError(f"{source}: label{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(map(str, missing))} not in the image (no voxel has it)")
    lo, hi = region_of_interest(arr, organs, spacing, settings.margin_mm)
    roi = arr[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
    codes, region_of_code = cgal_codes(roi, organs, tissue, extra_labels)
    with Mesher() as mesher:
        points, tets, regions, inverted, settings, notes = bounded_mesh(codes, region_of_code, organs, lo, hi,
                                                                        label_image, settings, mesher, source)

    keep = _large_components(tets)
    if not keep.all():
        notes.append(f"dropped {int((~keep).sum())} tetrahedra in small disconnected pieces of the mesh")
        tets, regions = tets[keep], regions[keep]
    lost = [lab for lab in organs if not np.any(regions == lab)]
    if lost:
        raise InputError(f"{source}: label{'s' if len(lost) > 1 else ''} {', '.join(map(str, lost))} "
                         f"too small to be meshed with `size_mm`={settings.size_mm:g}, "
                         f"`facet_distance_mm`={settings.facet_distance(spacing):g}; use smaller values")
    mesh = make_mesh(points, tets, regions, source=source)
    notes = notes + mesh.notes + [
        f"meshed ROI voxels {lo.tolist()}..{hi.tolist()} (x, y, z): {len(mesh.tets)} tetrahedra, "
        f"{len(mesh.points)} nodes, {inverted} inverted by the mesher"]
    return LabelMesh(**{**vars(mesh), "notes": notes}, roi=(lo, hi), inverted_by_mesher=inverted)


def region_of_interest(arr, organs, spacing, margin_mm):
    """The inclusive voxel-index bounds (lo, hi), (x, y, z), of the organs' bounding box grown
    by the margin along each image axis and clipped to the image (margin None: the whole image)."""
    if margin_mm is None:
        return np.zeros(3, dtype=np.int64), np.array(arr.shape, dtype=np.int64) - 1
    lo, hi = bounding_box(np.isin(arr, organs))
    grow = np.ceil(margin_mm / spacing - 1e-9).astype(np.int64)
    return np.maximum(lo - grow, 0), np.minimum(hi + grow, np.array(arr.shape) - 1)


def cgal_codes(roi, organs, tissue, extra_labels):
    """The ROI's voxels as the small codes CGAL meshes, and the region label of each code.

    CGAL meshes label > 0 only, in 8 or 16 bits: codes 1 (tissue), 2, 3, ... (organs, then
    the extra labels present) whatever the label values, with a one-voxel border of 0 around
    the ROI so that the domain ends at the ROI's outer voxel faces (half a voxel beyond the
    outer centres)."""
    extra = [int(lab) for lab in extra_labels if int(lab) not in organs and int(lab) != tissue
             and np.any(roi == int(lab))]
    region_of_code = np.array([0, tissue] + [lab for lab in organs + extra if lab != tissue], dtype=np.int64)
    codes = np.ones(roi.shape, dtype=np.uint8 if len(region_of_code) < 256 else np.uint16)
    for code, lab in enumerate(region_of_code[2:], start=2):
        codes[roi == lab] = code
    return np.pad(codes, 1), region_of_code


def bounded_mesh(codes, region_of_code, organs, lo, hi, label_image, settings, mesher, source="label image"):
    """graded_mesh, its sizes grown first if CGAL's predicted count is beyond reach
    (within_reach), then made again with all sizes grown while it has more than
    settings.max_tets tetrahedra: (points, tets, regions, inverted, the settings it was made
    with, notes)."""
    spacing = np.array(label_image.GetSpacing(), dtype=np.float64)
    settings, note = within_reach(label_geometry(codes, spacing), spacing, settings, source)
    notes = [note] if note else []
    for _ in range(MAX_TETS_TRIES):
        points, tets, regions, inverted, graded_notes = graded_mesh(codes, region_of_code, organs, lo, hi,
                                                                    label_image, settings, mesher, source)
        if not settings.max_tets or len(tets) <= settings.max_tets:
            return points, tets, regions, inverted, settings, notes + graded_notes
        factor = MAX_TETS_MARGIN * (len(tets) / settings.max_tets) ** 0.5
        grown = settings.grown(factor, spacing)
        notes.append(f"{len(tets)} tetrahedra at `size_mm` {settings.size_mm:g} (tissue {settings.tissue_size():g}) "
                     f"exceed `max_tets` {settings.max_tets}: meshed again at {grown.size_mm:.3g} "
                     f"(tissue {grown.tissue_size():.3g}, facet distance {grown.facet_distance_mm:.3g})")
        settings = grown
    raise InputError(f"{source}: no mesh within `max_tets` {settings.max_tets} after {MAX_TETS_TRIES} tries "
                     f"(last {len(tets)} tetrahedra); raise it or the mesh size", collective=True)


def graded_mesh(codes, region_of_code, organs, lo, hi, label_image, settings, mesher, source="label image"):
    """CGAL's mesh at size_mm, its tissue and fixed regions meshed again with gmsh, growing
    away from the organs (grading.graded), unless settings ask for a uniform mesh (tissue
    size = size_mm) or the grading fails (said in a note; CGAL's mesh is kept):
    (points, tets, regions, inverted by CGAL, notes)."""
    from .grading import graded

    points, tets, regions, inverted = cgal_mesh(codes, region_of_code, lo, label_image, settings, mesher, source)
    if settings.tissue_size() == settings.size_mm:
        return points, tets, regions, inverted, []
    corner = np.array([[(hi[a] + 0.5) if (c >> a) & 1 else (lo[a] - 0.5) for a in range(3)] for c in range(8)])
    result, why = graded(points, tets, regions, organs, settings.grading_band_mm, settings.grading_rate,
                         settings.tissue_size(), box=physical_points(label_image, corner),
                         facet_distance=settings.facet_distance(label_image.GetSpacing()), gmsh=partial(mesher, "fill"))
    if result is None:
        return points, tets, regions, inverted, [f"the tissue is not graded ({why}): CGAL's uniform mesh is used"]
    points, tets, new_regions = _canonical_order(*result)  # gmsh's tetrahedra are positive (make_mesh checks)
    return points, tets, new_regions, inverted, []


def cgal_mesh(codes, region_of_code, lo, label_image, settings, mesher, source="label image"):
    """CGAL's mesh of the codes at settings.size_mm (run by mesher, a Mesher or
    mesher.task's in-process equivalent), in physical coordinates with positive tetrahedra:
    (points, tets, regions, number of tetrahedra the mesher made inverted)."""
    spacing = np.array(label_image.GetSpacing(), dtype=np.float64)
    # pygalmesh writes the voxel sizes with 6 decimals: in units of the largest spacing
    # they keep 6 significant digits, and the points are divided by the sizes as written,
    # so the mapping back to voxel indices is exact whatever the spacing.
    unit = float(spacing.max())
    written = np.array([float(f"{s:f}") for s in spacing / unit])
    try:
        raw, tets, refs = mesher("cgal", codes, tuple(written), settings.size_mm / unit,
                                 settings.facet_distance(spacing) / unit, settings.min_facet_angle,
                                 settings.max_radius_edge_ratio, settings.exude_bound, settings.seed)
    except MesherError as exc:
        raise InputError(f"{source}: CGAL could not mesh it ({exc})") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc.marked}") from None
    cgal = raw / written  # indices into `codes`
    codes_of_refs = _codes_of_refs(codes, cgal, tets, refs)
    points, tets, refs = _canonical_order(cgal, tets, refs)
    points = physical_points(label_image, points - 1.0 + lo)
    # CGAL's tetrahedra are positive in its own (right-handed, voxel-scaled) frame; a
    # direction matrix with det < 0 mirrors them, which is a change of frame, not inversion.
    handed = np.sign(np.linalg.det(direction_matrix(label_image)))
    vol = signed_volumes(points, tets) * handed
    inverted = int(np.sum(vol <= 0))
    if handed < 0:
        tets = tets[:, [0, 2, 1, 3]]
    return points, tets, region_of_code[codes_of_refs[refs]], inverted


# --- checks of the arguments ----------------------------------------------------------------


def _number(value, name, positive=True):
    """value as a float, or an InputError naming the parameter `name`."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not np.isfinite(x) or x < 0 or (positive and x == 0):
        raise InputError(f"`{name}` must be a {'positive' if positive else 'non-negative'} number "
                         f"(got {value!r})", collective=True)
    return x


def _present(arr, labels):
    """For each label, whether any voxel has it (a pass per label: cheaper than sorting the image)."""
    return {lab: bool(np.any(arr == lab)) for lab in labels}


# --- CGAL -----------------------------------------------------------------------------------

def _codes_of_refs(codes, cgal, tets, refs):
    """The label code of each subdomain id CGAL wrote.

    CGAL's medit writer numbers the subdomains present in the mesh 1, 2, ... in increasing
    order of their labels, so the ids shift when a label is absent (e.g. no tissue when the
    margin is 0).  Each id is given the code most of its tetrahedra's centres fall on.
    """
    centre = np.rint(cgal[tets].mean(axis=1)).astype(np.int64)
    centre = np.clip(centre, 0, np.array(codes.shape) - 1)
    under = codes[centre[:, 0], centre[:, 1], centre[:, 2]].astype(np.int64)
    votes = np.zeros((refs.max() + 1, int(codes.max()) + 1), dtype=np.int64)
    np.add.at(votes, (refs, under), 1)
    votes[:, 0] = 0  # a tetrahedron at the domain's edge may have its centre on the border voxels
    return votes.argmax(axis=1)


def _canonical_order(points, tets, refs):
    """Nodes sorted by coordinates and tetrahedra by nodes, keeping each one's orientation.

    CGAL's output order depends on memory addresses: the same mesh comes out in a different
    order from run to run.  Sorting makes the arrays identical for identical meshes.
    """
    node_order = np.lexsort(points.T[::-1])
    renum = np.empty(len(points), dtype=np.int64)
    renum[node_order] = np.arange(len(points))
    tets = renum[tets]
    perm = np.argsort(tets, axis=1)
    t = np.take_along_axis(tets, perm, axis=1)
    a, b = np.triu_indices(4, 1)
    odd = np.sum(perm[:, a] > perm[:, b], axis=1) % 2 == 1
    t[odd] = t[odd][:, [0, 1, 3, 2]]  # an odd sort would reverse the orientation: undo it
    order = np.lexsort(t.T[::-1])
    return points[node_order], t[order], refs[order]


def _large_components(tets):
    """Mask of the tetrahedra in face-connected components that are not tiny (see TINY_COMPONENT)."""
    m = len(tets)
    key = np.sort(tets[:, TET_FACES].reshape(-1, 3), axis=1)
    owner = np.repeat(np.arange(m), 4)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    pair = np.flatnonzero(np.all(ks[1:] == ks[:-1], axis=1))
    a, b = owner[order[pair]], owner[order[pair + 1]]
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    _, comp = csgraph.connected_components(graph, directed=False)
    size = np.bincount(comp)
    return size[comp] >= TINY_COMPONENT * size.max()
