"""Meshing of label images with CGAL, in physical space (the image of tests.helpers.labelimage)."""
import os

import numpy as np
import pytest

from taoreg.errors import InputError
from taoreg.imaging.refsurface import surfaces_from_labels
from taoreg.inverse.surfaces import boundary_surface, count_open_edges, organ_faces
from taoreg.mesh.labels import EXUDE_BOUND, MeshingSettings, mesh_from_labels, region_of_interest
from taoreg.mesh.quality import quality
from taoreg.mesh.tetmesh import (
    TET_FACES,
    boundary_faces,
    face_area_normals,
    signed_volumes,
)
from tests.helpers.labelimage import (
    DIRECTIONS,
    OPTS,
    ORGANS,
    RADII,
    SHAPE,
    SPACING,
    TISSUE,
    organ_labels,
    surface_distance,
    to_image,
    to_index,
)


@pytest.fixture(scope="module")
def labels():
    return organ_labels()


@pytest.fixture(scope="module", params=sorted(DIRECTIONS))
def case(request, labels):
    img = to_image(labels, DIRECTIONS[request.param])
    return img, mesh_from_labels(img, ORGANS, TISSUE, **OPTS)


def test_cgal_frame_is_voxel_centres():
    """A box of voxels 5..14 in a 20^3 image of 1 x 2 x 3 mm voxels: its mesh spans index
    4.5..14.5 along every axis, i.e. CGAL puts voxel i's centre at i * voxel size."""
    lab = np.zeros((20, 20, 20), np.uint8)
    lab[5:15, 5:15, 5:15] = 2
    img = to_image(lab, np.eye(3), spacing=(1.0, 2.0, 3.0), origin=(0.0, 0.0, 0.0))
    m = mesh_from_labels(img, [2], TISSUE, margin_mm=0.0, size_mm=3.0, facet_distance_mm=0.3)
    idx = m.points / np.array([1.0, 2.0, 3.0])
    assert np.allclose(idx.min(axis=0), 4.5, atol=0.05) and np.allclose(idx.max(axis=0), 14.5, atol=0.05)
    assert set(m.labels) == {2}  # margin 0: the ROI is the organ's box, no tissue


def test_interfaces_conform(case):
    img, m = case
    assert set(m.labels) == {TISSUE, 2, 3}  # label 5 was not asked for: it is tissue
    # Every face is in one tetrahedron (outer boundary) or two (inside): no hanging faces.
    key = np.sort(m.tets[:, TET_FACES].reshape(-1, 3), axis=1)
    uniq, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    assert set(count.tolist()) <= {1, 2}
    faces, inner, outer = boundary_faces(m.tets, m.regions)
    iface = outer >= 0
    assert iface.any()
    fkey = np.sort(faces[iface], axis=1)
    pos = np.searchsorted(uniq.view([("", uniq.dtype)] * 3).ravel(), fkey.view([("", fkey.dtype)] * 3).ravel())
    assert np.all(count[pos] == 2) and np.all(inner[iface] != outer[iface])
    # Each region's boundary is a closed surface, which it cannot be across a non-conforming interface.
    for lab in m.labels:
        assert count_open_edges(boundary_surface(m, lab).triangles) == 0
    # The organs lie inside the ROI: only tissue reaches the outer boundary.
    assert set(inner[~iface].tolist()) == {TISSUE}


def test_touching_organs_share_their_interface(case, labels):
    _, m = case
    faces, inner, outer = boundary_faces(m.tets, m.regions)
    area = np.linalg.norm(face_area_normals(m.points, faces[(inner == 2) & (outer == 3)]), axis=1).sum()
    back = np.linalg.norm(face_area_normals(m.points, faces[(inner == 3) & (outer == 2)]), axis=1).sum()
    assert area == pytest.approx(back, rel=1e-12)
    # The voxel faces between the halves, and the ellipse cut half a voxel off the centre.
    voxel_area = np.sum((labels[:-1] == 2) & (labels[1:] == 3)) * SPACING[1] * SPACING[2]
    x = 0.5 * SPACING[0] / RADII[0]
    analytic = np.pi * RADII[1] * RADII[2] * (1 - x ** 2)
    assert area == pytest.approx(voxel_area, rel=0.1)
    assert area == pytest.approx(analytic, rel=0.1)


def test_region_volumes_match_the_labels(case, labels):
    _, m = case
    lo, hi = m.roi
    roi = labels[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
    vox = float(np.prod(SPACING))
    vol = signed_volumes(m.points, m.tets)
    for lab in ORGANS:
        assert vol[m.regions == lab].sum() == pytest.approx(np.sum(roi == lab) * vox, rel=0.05)
    assert vol.sum() == pytest.approx(roi.size * vox, rel=0.02)  # the whole ROI box is meshed


def test_quality_and_orientation(case):
    _, m = case
    q = quality(m)
    assert q["inverted"] == 0 and np.all(signed_volumes(m.points, m.tets) > 0)
    assert not any("reoriented" in n for n in m.notes)  # a mirroring direction is not an inversion
    assert q["tetrahedra"] == len(m.tets) and q["nodes"] == len(m.points)
    assert q["min_dihedral_deg"] > 3.0 and q["slivers"] <= 0.001 * len(m.tets)
    assert 0.05 < q["radius_ratio_min"] <= q["radius_ratio_mean"] <= 1.0
    assert q["radius_ratio_mean"] > 0.6


def test_mesh_sits_on_the_label_image(case, labels):
    img, m = case
    # Tetrahedra centres looked up in the image with SimpleITK's transform: the label there
    # is the tetrahedron's region (except for a few that straddle a voxelated boundary).
    organ = np.isin(m.regions, ORGANS)
    sample = np.flatnonzero(organ)[::7]
    idx = np.rint(to_index(img, m.points[m.tets[sample]].mean(axis=1))).astype(int)
    found = labels[idx[:, 0], idx[:, 1], idx[:, 2]]
    assert np.mean(found == m.regions[sample]) > 0.95
    # Organ surface nodes lie on the marching-cubes surfaces of the same labels.
    surfs = surfaces_from_labels(img, ORGANS)
    for lab in ORGANS:
        nodes = np.unique(organ_faces(m, lab))
        d = surface_distance(m.points[nodes], surfs[lab])
        assert d.mean() < 0.5 * SPACING.min() and np.percentile(d, 95) < 0.5 * SPACING.max()
        # The check is sharp: it fails for the classic mistake of voxel corners for centres,
        # the same nodes shifted by half a voxel along each image axis.
        half = np.asarray(img.GetDirection()).reshape(3, 3) @ (0.5 * SPACING)
        assert surface_distance(m.points[nodes] + half, surfs[lab]).mean() > max(2 * d.mean(), 0.5 * SPACING.min())


def test_the_default_roi_is_the_whole_image(labels):
    assert MeshingSettings().margin_mm is None
    lo, hi = region_of_interest(labels, ORGANS, SPACING, None)
    assert np.array_equal(lo, [0, 0, 0]) and np.array_equal(hi, np.array(labels.shape) - 1)
    lo, hi = region_of_interest(labels, ORGANS, SPACING, 0.0)  # a margin 0: the organs' box
    assert np.all(hi - lo < np.array(labels.shape) - 1)


def test_roi_is_the_grown_bounding_box(case, labels):
    img, m = case
    organ = np.isin(labels, ORGANS)
    nz = [np.flatnonzero(organ.any(axis=tuple(a for a in range(3) if a != k))) for k in range(3)]
    grow = np.ceil(OPTS["margin_mm"] / SPACING).astype(int)
    lo = np.array([n[0] for n in nz]) - grow
    hi = np.array([n[-1] for n in nz]) + grow
    assert np.array_equal(m.roi[0], lo) and np.array_equal(m.roi[1], hi)
    idx = to_index(img, m.points)
    # The mesh ends at the outer faces of the ROI voxels, half a voxel beyond their centres.
    assert np.allclose(idx.min(axis=0), lo - 0.5, atol=0.05)
    assert np.allclose(idx.max(axis=0), hi + 0.5, atol=0.05)


def test_deterministic(labels):
    img = to_image(labels, DIRECTIONS["rotated"])
    a = mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    b = mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.tets, b.tets)
    assert np.array_equal(a.regions, b.regions)


def test_bad_input(labels):
    img = to_image(labels, np.eye(3))
    with pytest.raises(InputError, match="label 7 not in the image"):
        mesh_from_labels(img, [2, 7], TISSUE, **OPTS)
    empty = to_image(np.zeros(SHAPE, np.uint8), np.eye(3))
    with pytest.raises(InputError, match="label 2 not in the image"):
        mesh_from_labels(empty, [2], TISSUE, **OPTS)
    with pytest.raises(InputError, match="no labels given"):
        mesh_from_labels(img, [], TISSUE, **OPTS)
    with pytest.raises(InputError, match="tissue_label must be a non-negative integer"):
        mesh_from_labels(img, [2], -1, **OPTS)
    with pytest.raises(InputError, match="label must be a positive integer"):
        mesh_from_labels(img, [0, 2], TISSUE, **OPTS)
    with pytest.raises(InputError, match="size_mm must be a positive"):
        mesh_from_labels(img, [2], TISSUE, margin_mm=5.0, size_mm=0.0)
    with pytest.raises(InputError, match="must be a SimpleITK image"):
        mesh_from_labels(labels, [2], TISSUE, **OPTS)
    speck = labels.copy()
    speck[30, 30, 10] = 7  # one voxel: the mesher does not see it at 6 mm
    with pytest.raises(InputError, match="label 7 too small to be meshed with size_mm=6"):
        mesh_from_labels(to_image(speck, np.eye(3)), [2, 7], TISSUE, margin_mm=6.0, size_mm=6.0,
                         facet_distance_mm=2.0)
    with pytest.raises(InputError, match="margin_mm must be a non-negative number"):
        mesh_from_labels(img, [2], TISSUE, margin_mm="wide")


def test_cgal_output_is_kept_off_stderr(labels, capfd):
    img = to_image(labels, np.eye(3))
    mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    assert capfd.readouterr().err == ""


def test_a_cgal_failure_names_the_image(labels, monkeypatch):
    """mesh_from_labels names the image in the one line of a failure of CGAL's task."""
    from taoreg.mesh import labels as L

    img = to_image(labels, np.eye(3))

    class Failing(L.Mesher):
        def __call__(self, task, *args, **kwargs):
            raise InputError("CGAL returned no tetrahedra") if task == "cgal" else AssertionError(task)

    monkeypatch.setattr(L, "Mesher", Failing)
    with pytest.raises(InputError, match="^moving labels image m.nii.gz: CGAL returned no tetrahedra"):
        mesh_from_labels(img, ORGANS, TISSUE, source="moving labels image m.nii.gz", **OPTS)


class Spy:
    """A Mesher that records each task's arguments, or fails a task (fail: {task: message})."""

    def __init__(self, fail=None):
        from taoreg.mesh.mesher import Mesher

        self.seen, self.fail, self.real = [], fail or {}, Mesher

    def __call__(self):
        spy = self

        class Spied(self.real):
            def __call__(self, task, *args, **kwargs):
                from taoreg.mesh.mesher import MesherError

                spy.seen.append((task, args))
                if task in spy.fail:
                    raise MesherError(spy.fail[task])
                return super().__call__(task, *args, **kwargs)

        return Spied()


def test_exude_bound_reaches_cgal(labels, monkeypatch):
    from taoreg.mesh import labels as L

    img = to_image(labels, np.eye(3))
    spy = Spy()
    monkeypatch.setattr(L, "Mesher", spy)
    mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    mesh_from_labels(img, ORGANS, TISSUE, exude_bound=12.0, **OPTS)
    assert [args[6] for task, args in spy.seen if task == "cgal"] == [EXUDE_BOUND, 12.0]
    with pytest.raises(InputError, match="exude_bound"):
        mesh_from_labels(img, ORGANS, TISSUE, exude_bound=120.0, **OPTS)


def test_graded_by_default(labels):
    """The default mesh grows from the organ surfaces into the tissue (and the fixed region):
    fewer, larger tetrahedra there than with the tissue at the organs' size; the organs keep
    CGAL's tetrahedra, and every face still conforms (test_interfaces_conform)."""
    from taoreg.mesh.labels import TISSUE_GRADING

    img = to_image(labels, np.eye(3))
    opts = dict(OPTS, margin_mm=None)
    assert MeshingSettings(size_mm=3.0).tissue_size() == TISSUE_GRADING * 3.0
    graded = mesh_from_labels(img, ORGANS, TISSUE, extra_labels=[5], **opts)
    uniform = mesh_from_labels(img, ORGANS, TISSUE, extra_labels=[5], tissue_size_mm=3.0, **opts)
    assert len(graded.tets) < 0.8 * len(uniform.tets)

    def tissue_volume(m, far):
        organ_nodes = m.points[np.unique(m.tets[np.isin(m.regions, ORGANS)])]
        centres = m.points[m.tets].mean(axis=1)
        d = np.min(np.linalg.norm(centres[:, None] - organ_nodes[None, ::4], axis=-1), axis=1)
        pick = (m.regions == TISSUE) & ((d > 6.0) if far else (d < 2.0))
        return np.median(np.abs(signed_volumes(m.points, m.tets[pick])))

    # far from the organs the tissue's tetrahedra are larger than next to them, and than uniform ones
    assert tissue_volume(graded, True) > 1.5 * tissue_volume(graded, False)
    assert tissue_volume(graded, True) > 1.5 * tissue_volume(uniform, True)
    organ = lambda m: np.sort(np.round(m.points[m.tets[np.isin(m.regions, ORGANS)]].mean(axis=1), 9), axis=0)  # noqa: E731
    assert np.array_equal(organ(graded), organ(uniform))
    assert not any("not graded" in n for n in graded.notes)
    assert quality(graded)["inverted"] == 0


def test_a_failed_grading_keeps_cgals_mesh(labels, monkeypatch):
    from taoreg.mesh import labels as L

    img = to_image(labels, np.eye(3))
    monkeypatch.setattr(L, "Mesher", Spy(fail={"fill": "no 3-D mesh"}))
    m = mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    uniform = mesh_from_labels(img, ORGANS, TISSUE, **dict(OPTS, tissue_size_mm=OPTS["size_mm"]))
    assert np.array_equal(m.tets, uniform.tets)
    assert any("the tissue is not graded (no 3-D mesh)" in n for n in m.notes)


DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data")


def test_graded_mesh_keeps_every_region():
    """The independent pelvic case on which the graded mesh lost the whole tissue (label 4, the
    largest): at the defaults every label is there with its voxels' volume (CGAL's surfaces
    approximate the voxel faces), and the tissue is graded."""
    import SimpleITK as sitk

    img = sitk.ReadImage(os.path.join(DATA, "pelvic_ct_labels.nii.gz"))
    m = mesh_from_labels(img, [1, 2, 3], 4, extra_labels=[5])
    assert not any("not graded" in n for n in m.notes), m.notes
    assert len(m.tets) < 60000  # graded: CGAL's uniform mesh has 102,933
    voxels = np.bincount(sitk.GetArrayFromImage(img).ravel()) * np.prod(img.GetSpacing())
    volume = signed_volumes(m.points, m.tets)
    for lab in (1, 2, 3, 4, 5):
        assert volume[m.regions == lab].sum() == pytest.approx(voxels[lab], rel=0.1), lab
    assert quality(m)["inverted"] == 0


def test_a_grading_that_loses_a_region_keeps_cgals_mesh(labels, monkeypatch):
    """Whatever gmsh makes of it, a graded mesh whose regions do not keep CGAL's volumes is not
    used: CGAL's mesh is, and a note says why."""
    from taoreg.mesh import grading

    img = to_image(labels, np.eye(3))
    real = grading.classify

    def loses_the_tissue(*args):
        regions, why = real(*args)
        return np.where(regions == TISSUE, ORGANS[0], regions), why  # as if gmsh had put it in an organ

    monkeypatch.setattr(grading, "classify", loses_the_tissue)
    m = mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    uniform = mesh_from_labels(img, ORGANS, TISSUE, **dict(OPTS, tissue_size_mm=OPTS["size_mm"]))
    assert np.array_equal(m.tets, uniform.tets)
    assert any(f"the tissue is not graded (region {TISSUE} came out with 0 mm^3 instead of CGAL's" in n
               for n in m.notes), m.notes


def test_max_tets_bounds_the_mesh(labels):
    img = to_image(labels, np.eye(3))
    full = mesh_from_labels(img, ORGANS, TISSUE, **OPTS)
    bound = int(0.6 * len(full.tets))
    m = mesh_from_labels(img, ORGANS, TISSUE, max_tets=bound, **OPTS)
    assert len(m.tets) <= bound and set(m.labels) == set(full.labels)
    assert any("exceed `max_tets`" in n and "meshed again" in n for n in m.notes)
    with pytest.raises(InputError, match="no mesh within max_tets 10 after"):
        mesh_from_labels(img, ORGANS, TISSUE, max_tets=10, **OPTS)
    with pytest.raises(InputError, match="max_tets must be a whole number"):
        MeshingSettings(max_tets=2.5)
    for seed in (-1, 2.5, "abc"):  # CGAL's random seed, checked like every other field
        with pytest.raises(InputError, match="seed"):
            MeshingSettings(seed=seed)


def test_grading_with_tissue_label_0(labels):
    """Tissue 0 (as in a mask) with a fixed region: the outside is not a region, so the fixed
    region is not taken for the box; the organs and the fixed region keep their volumes (their
    surfaces are CGAL's), the tissue its own to CGAL's outer surface, within 0.05 voxel of the
    box gmsh meshes instead."""
    img = to_image(labels, np.eye(3))
    opts = dict(OPTS, margin_mm=None)
    graded = mesh_from_labels(img, ORGANS, 0, extra_labels=[5], **opts)
    uniform = mesh_from_labels(img, ORGANS, 0, extra_labels=[5], tissue_size_mm=3.0, **opts)
    assert not any("not graded" in n for n in graded.notes) and len(graded.tets) < len(uniform.tets)
    assert set(graded.labels) == set(uniform.labels) == {0, 2, 3, 5}
    # the outer boundary is gmsh's box, on the ROI's outer voxel faces exactly
    faces, _, beyond = boundary_faces(graded.tets, graded.regions)
    outer = np.unique(faces[beyond < 0])
    idx = to_index(img, graded.points[outer])
    lo, hi = graded.roi
    on_face = np.isclose(idx, lo - 0.5, atol=1e-6) | np.isclose(idx, hi + 0.5, atol=1e-6)
    assert on_face.any(axis=1).all()
    for lab in (0, 2, 3, 5):
        v = [np.abs(signed_volumes(m.points, m.tets[m.regions == lab])).sum() for m in (graded, uniform)]
        assert v[0] == pytest.approx(v[1], rel=0.01 if lab == 0 else 1e-9)
