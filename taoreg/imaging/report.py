"""report.png: a one-page quality-assurance sheet of an image registration.

Conventions: coordinates are ITK's physical ones, in mm, LPS (x to the patient's left, y
posterior, z superior).  The displacement field D lives on the reference grid and maps the
reference point y to the moving point y + D(y) (reference -> moving); the mesh's nodal
displacement u runs the other way, moving -> reference (the node x goes to x + u(x)).

The slices are drawn in physical space, never by array index: each volume shown is resampled
(SimpleITK; linear for intensities and the field, nearest for labels) onto one slice of an
axis-aligned LPS grid (identity direction, the reference's spacing permuted to the axes it
runs along) that covers the reference image.  The picture therefore depends only on the
anatomy, not on how an image is stored: a NIfTI with a flipped direction matrix looks the same
as its identity-direction copy.  Only the slices drawn are resampled, so a clinical volume
costs no more than the demo's.  Panels follow the radiological convention:

- axial (constant z): the patient's right on the image's left, anterior at the top;
- coronal (constant y): superior at the top, right on the left;
- sagittal (constant x): superior at the top, anterior on the left.

The sheet (write_qa_report): the moving anatomy before (on the reference grid, identity) and
after (warped) registration in three planes through the centroid of the shown organ (the one
named prostate, else the first), with the reference organs' contours in red and the shown
organ's moving (warped) contour in blue; |D| and det(I + grad D) of the field with the
inverted elements of the FE map marked; the numbers (Dice, surface distances, E with its
standard deviation, the map's quality); and the optimizer's convergence.
"""
from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from ..fem.element import deformation_jacobians
from ..labels import label_name
from ..grid import direction_matrix, physical_bounds
from .metrics import jacobian_determinant

# plane: its normal axis, the LPS axes across (left to right) and up the panel, whether the
# vertical coordinate grows downwards, and the patient directions at the panel's left, right,
# top and bottom edges.  Horizontal coordinates always grow to the right: x (to the patient's
# left) in axial and coronal views puts the patient's right on the image's left, y (posterior)
# in sagittal views puts anterior on the left.
PLANES = {
    "axial": dict(normal=2, across=0, up=1, down=True, letters=("R", "L", "A", "P")),
    "coronal": dict(normal=1, across=0, up=2, down=False, letters=("R", "L", "S", "I")),
    "sagittal": dict(normal=0, across=1, up=2, down=False, letters=("A", "P", "S", "I")),
}
AXIS_NAMES = "xyz"
FIGSIZE = (20, 14)  # inches; 1600 x 1120 pixels at DPI
DPI = 80


# --- text ---------------------------------------------------------------------------------

def _safe(text):
    """Text that matplotlib draws as it is: an unescaped '$' would start mathtext, and a label
    name such as '$x$' (or a lone '$') would be rendered as a formula or refused."""
    return str(text).replace("$", r"\$")


def _name(label, names):
    return _safe(label_name(label, names))


def _cell(label, names, width):
    """The label's name cut and padded to width characters (counted before escaping, as drawn)."""
    return _safe(f"{label_name(label, names)[:width]:<{width}}")


def _by_label(mapping, label):
    """mapping[label] whether its keys are ints or the strings JSON made of them; None if absent."""
    if not mapping:
        return None
    for key in (int(label), str(int(label))):
        if key in mapping:
            return mapping[key]
    return None


def _count(n, noun):
    """'0 inverted elements', '1 inverted element'."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


def shown_organ(organs, names):
    """The organ drawn in blue: the one named prostate, else the first."""
    for organ in organs:
        if names.get(organ, "").lower() == "prostate":
            return organ
    return organs[0]


# --- the display grid and its slices ------------------------------------------------------

@dataclass(frozen=True)
class DisplayGrid:
    """An axis-aligned LPS grid (identity direction): voxel centres origin + spacing * index,
    index in [0, size) per axis (x, y, z)."""

    origin: np.ndarray
    spacing: np.ndarray
    size: np.ndarray


@dataclass(frozen=True)
class SlicePlane:
    """One slice of a DisplayGrid.  grid: that slice as an empty sitk.Image (the resampling
    target); position: its coordinate (mm) along the plane's normal; extent: the panel's
    (left, right, bottom, top) in mm, for imshow and contour with origin="upper"."""

    plane: str
    position: float
    extent: tuple
    grid: sitk.Image

    @property
    def title(self):
        return f"{self.plane} {AXIS_NAMES[PLANES[self.plane]['normal']]} = {self.position:.1f} mm"

    def thickness(self):
        return float(self.grid.GetSpacing()[PLANES[self.plane]["normal"]])

    def project(self, points):
        """Panel coordinates (horizontal, vertical; mm) of the points (k, 3) within one slice
        thickness of the plane."""
        p = PLANES[self.plane]
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        near = np.abs(points[:, p["normal"]] - self.position) <= self.thickness()
        return points[near, p["across"]], points[near, p["up"]]


def display_grid(reference):
    """The axis-aligned LPS grid that covers the reference image's voxel centres, with the
    reference's spacing along the axes its index axes run along (the spacing itself when the
    direction is a permutation with signs, as NIfTI's flips are; the finest spacing on every
    axis for an oblique direction)."""
    R = np.abs(direction_matrix(reference))
    spacing = np.asarray(reference.GetSpacing(), dtype=float)
    along = np.argmax(R, axis=1)  # the index axis that runs along each physical axis
    spacing = spacing[along] if len(set(along.tolist())) == 3 else np.full(3, spacing.min())
    lo, hi = physical_bounds(reference)
    # the rounding keeps a permuted grid's voxel centres exactly on the reference's
    size = np.floor((hi - lo) / spacing + 0.5).astype(np.int64) + 1
    return DisplayGrid(origin=lo, spacing=spacing, size=size)


def slice_plane(grid, plane, point):
    """The slice of the display grid of the given plane nearest to the point (3,) (mm)."""
    p = PLANES[plane]
    n = p["normal"]
    k = int(np.clip(np.round((point[n] - grid.origin[n]) / grid.spacing[n]), 0, grid.size[n] - 1))
    size = grid.size.copy()
    size[n] = 1
    origin = grid.origin.copy()
    origin[n] += k * grid.spacing[n]
    target = sitk.Image([int(s) for s in size], sitk.sitkUInt8)
    target.SetOrigin(tuple(origin))
    target.SetSpacing(tuple(grid.spacing))  # identity direction: a new image's default
    edges = []
    for axis in (p["across"], p["up"]):
        first = grid.origin[axis] - grid.spacing[axis] / 2
        edges.append((first, first + grid.size[axis] * grid.spacing[axis]))
    (left, right), (low, high) = edges
    bottom, top = (high, low) if p["down"] else (low, high)
    return SlicePlane(plane, float(origin[n]), (left, right, bottom, top), target)


def _slab(sp, layers):
    """The slice's grid thickened to `layers` (odd) slices centred on it."""
    n = PLANES[sp.plane]["normal"]
    size = list(sp.grid.GetSize())
    size[n] = layers
    origin = np.array(sp.grid.GetOrigin())
    origin[n] -= (layers // 2) * sp.grid.GetSpacing()[n]
    slab = sitk.Image(size, sitk.sitkUInt8)
    slab.SetOrigin(tuple(origin))
    slab.SetSpacing(sp.grid.GetSpacing())
    return slab


def _panel_array(array, plane):
    """The middle slice along the plane's normal of an array [z, y, x, ...] of a display-grid
    image, as the panel shows it: row 0 at the top, column 0 at the left."""
    p = PLANES[plane]
    # numpy's axes are (z, y, x): physical axis a is numpy axis 2 - a
    a = np.moveaxis(array, [2 - p["normal"], 2 - p["up"], 2 - p["across"]], [0, 1, 2])
    a = a[a.shape[0] // 2]
    return a if p["down"] else a[::-1]


def sample(image, sp, labels=False):
    """The image on the slice, as the panel shows it (row 0 at the top): nearest neighbour and
    0 outside for labels, else linear, float32, and NaN outside the image (drawn as the
    background).  The image's own direction matrix is honoured by SimpleITK."""
    if labels:
        out = sitk.Resample(image, sp.grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    else:
        out = sitk.Resample(image, sp.grid, sitk.Transform(), sitk.sitkLinear, float("nan"), sitk.sitkFloat32)
    return _panel_array(sitk.GetArrayFromImage(out), sp.plane)


def field_slices(field, sp):
    """|D| (mm) and det(I + grad D) of the displacement field on the slice.  The field is
    resampled on a slab of three slices, so that metrics.jacobian_determinant has its
    derivatives along the normal too; outside the field's grid D is 0 (det 1), as ITK takes it."""
    slab = sitk.Resample(field, _slab(sp, 3), sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkVectorFloat64)
    magnitude = np.linalg.norm(_panel_array(sitk.GetArrayViewFromImage(slab), sp.plane), axis=-1)
    det = _panel_array(sitk.GetArrayFromImage(jacobian_determinant(slab)), sp.plane)
    return magnitude, det


def organ_centre(labels, organ):
    """The physical centroid (mm) of the organ in the label image; the centre of the image's
    box when the organ is absent."""
    stats = sitk.LabelShapeStatisticsImageFilter()
    stats.ComputePerimeterOff()  # not needed, and the slowest part on a clinical volume
    stats.Execute(labels)
    if organ in stats.GetLabels():
        return np.array(stats.GetCentroid(organ))
    lo, hi = physical_bounds(labels)
    return (lo + hi) / 2


# --- numbers ------------------------------------------------------------------------------

def inverted_element_centroids(points, tets, displacement):
    """The centroids in reference space (mean of x + u(x) over the four nodes) of the
    tetrahedra that the FE map inverts, det(I + grad u) <= 0: (k, 3)."""
    dets = deformation_jacobians(points, tets, displacement)
    moved = np.asarray(points) + np.asarray(displacement)
    return moved[np.asarray(tets)[dets <= 0]].mean(axis=1).reshape(-1, 3)


def intensity_window(values, percentiles=(1.0, 99.0)):
    """(low, high): the given percentiles of the finite values, widened to a non-empty range."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(v, percentiles)
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    return float(lo), float(hi)


def identifiable(E, sd):
    """Whether an estimated modulus is determined by the data: a finite standard deviation no
    larger than the value (coefficient of variation <= 1)."""
    return E is not None and sd is not None and bool(np.isfinite(sd)) and sd <= E


def summary_lines(reg, names):
    """The sheet's numbers as (text, colour) lines: per organ Dice and mean surface distance
    before -> after, E ± sd of the estimated labels, the map's quality, the landmark error
    (with reference landmarks), the landmarks left outside the mesh."""
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    s = reg.summary or {}
    width = min(max([len(label_name(l, names)) for l in (*reg.organs, *reg.estimated)] + [5]), 16)
    lines = [(f"{'organ':<{width}}  Dice before -> after   mean surface (mm)", "black")]
    for organ, m in (s.get("organs") or {}).items():
        lines.append((f"{_cell(organ, names, width)}  {f(m.get('dice_before'), '.3f'):>6} -> "
                      f"{f(m.get('dice_after'), '.3f'):<6}       {f(m.get('surface_mean_mm_before'), '.2f'):>6} -> "
                      f"{f(m.get('surface_mean_mm_after'), '.2f')}", "black"))
    lines.append(("", "black"))
    if reg.estimated:
        lines.append(("E (kPa), estimated:", "black"))
    for label in reg.estimated:
        E = _by_label(reg.E, label)
        sd = _by_label(reg.E_sd, label)
        text = f"{_cell(label, names, width)}  {f(E, '.3g')}"
        if reg.E_sd is None:
            lines.append((text + "  (no standard deviation computed)", "black"))
        elif identifiable(E, sd):
            lines.append((text + f" ± {sd:.2g}", "black"))
        else:
            lines.append((text + f" ± {f(sd, '.2g')}  not identifiable", "red"))
    fixed = [l for l in sorted(reg.E, key=int) if int(l) not in {int(e) for e in reg.estimated}]
    if fixed:
        lines.append(("E (kPa), given: " + ", ".join(f"{_name(l, names)} {reg.E[l]:.3g}" for l in fixed), "black"))
    lines.append(("", "black"))
    mp = s.get("map") or {}
    inverted = mp.get("inverted_elements")
    count = "? inverted elements" if inverted is None else _count(inverted, "inverted element")
    lines.append((f"map: min det(I + grad u) {f(mp.get('min_jacobian'), '.3f')}, {count}",
                  "red" if inverted else "black"))
    error = s.get("landmark_error_mm")
    if error:
        lines.append((f"landmark error ({error['count']}): mean {error['before']['mean']:.2f} -> "
                      f"{error['after']['mean']:.2f} mm, max {error['before']['max']:.2f} -> "
                      f"{error['after']['max']:.2f} mm", "black"))
    outside = s.get("landmarks_outside_mesh")
    if outside is not None:
        lines.append((f"landmarks outside the mesh: {outside}", "red" if outside else "black"))
    if "converged" in s:
        lines.append((f"converged: {'yes' if s['converged'] else 'no'}", "black" if s["converged"] else "red"))
    return lines


# --- panels -------------------------------------------------------------------------------

def _orientation_letters(ax, plane):
    """The patient directions at the panel's edges."""
    left, right, top, bottom = PLANES[plane]["letters"]
    # on a dark box: the panels range from black to white
    style = dict(transform=ax.transAxes, color="yellow", fontsize=10, fontweight="bold",
                 bbox=dict(facecolor="black", alpha=0.6, edgecolor="none", pad=1.5))
    ax.text(0.02, 0.5, left, ha="left", va="center", **style)
    ax.text(0.98, 0.5, right, ha="right", va="center", **style)
    ax.text(0.5, 0.98, top, ha="center", va="top", **style)
    ax.text(0.5, 0.02, bottom, ha="center", va="bottom", **style)


def _contours(ax, sp, labels, organs, color, width):
    for organ in organs:
        mask = labels == organ
        if mask.any() and not mask.all():  # an organ may miss the slice
            ax.contour(mask.astype(float), [0.5], colors=color, linewidths=width, extent=sp.extent, origin="upper")


def _image(ax, sp, pixels, window):
    """Intensities in grey within the window, or (window None) labels in categorical colours
    on black (label 0 left out)."""
    import matplotlib

    ax.set_facecolor("black")  # also where an intensity image does not reach (NaN)
    if window is not None:
        ax.imshow(pixels, cmap="gray", vmin=window[0], vmax=window[1], extent=sp.extent, origin="upper",
                  interpolation="nearest")
    else:
        cmap = matplotlib.colormaps["tab20"]
        ax.imshow(np.ma.masked_equal(pixels, 0) % cmap.N, cmap=cmap, vmin=-0.5, vmax=cmap.N - 0.5,
                  extent=sp.extent, origin="upper", interpolation="nearest")


def _finish(ax, sp, title):
    _orientation_letters(ax, sp.plane)
    ax.set_title(title, fontsize=10)
    ax.tick_params(labelsize=7)


def _anatomy_panel(ax, sp, row, reference, organs, shown, window):
    _image(ax, sp, row["pixels"][sp.plane], window)
    _contours(ax, sp, reference[sp.plane], organs, "red", 1.0)
    _contours(ax, sp, row["labels"][sp.plane], [shown], "deepskyblue", 1.3)
    _finish(ax, sp, f"{row['name']}: {sp.title}")


def _magnitude_panel(fig, ax, sp, magnitude):
    im = ax.imshow(magnitude, cmap="viridis", vmin=0, extent=sp.extent, origin="upper", interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="|D| (mm)")
    _finish(ax, sp, f"|D|, {sp.title}")


def _jacobian_panel(fig, ax, sp, det, inverted):
    """det(I + grad D) on a diverging scale around 1 (contraction blue, expansion red), the
    folds (det <= 0) outlined, and the inverted elements near the slice marked."""
    from matplotlib.colors import TwoSlopeNorm

    lo, hi = float(np.nanmin(det)), float(np.nanmax(det))
    norm = TwoSlopeNorm(vcenter=1.0, vmin=min(lo, 0.5), vmax=max(hi, 1.5))
    im = ax.imshow(det, cmap="RdBu_r", norm=norm, extent=sp.extent, origin="upper", interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="det(I + grad D)")
    if lo <= 0 < hi:
        ax.contour(det, [0.0], colors="black", linewidths=1.0, extent=sp.extent, origin="upper")
    h, v = sp.project(inverted)
    if len(h):
        ax.plot(h, v, "x", color="magenta", ms=8, mew=2)
        ax.set_xlim(sp.extent[0], sp.extent[1])  # the markers must not widen the panel
        ax.set_ylim(sp.extent[2], sp.extent[3])
    what = _count(len(inverted), "inverted element")
    if len(inverted):
        what += f" ({len(h)} marked x near this slice)"
    _finish(ax, sp, f"det(I + grad D), {sp.title}\n{what}")


def _text_panel(ax, lines):
    ax.axis("off")
    step = min(0.055, 1.0 / max(len(lines), 1))
    for i, (text, color) in enumerate(lines):
        ax.text(0.0, 1.0 - i * step, text, transform=ax.transAxes, va="top", ha="left", family="monospace",
                fontsize=9, color=color)
    ax.set_title("numbers", fontsize=10)


def _convergence_panels(ax, ax_E, history, organs, names, E_sd):
    """Phi and the RMS surface distance per iteration, and E of the estimated organs (the
    final value with its standard deviation in the legend)."""
    if not history:
        for a in (ax, ax_E):
            a.axis("off")
            a.text(0.5, 0.5, "no optimizer history", transform=a.transAxes, ha="center", va="center")
        return
    its = np.arange(len(history))
    ax.semilogy(its, [max(h["objective"], 1e-12) for h in history], "k-")
    ax.set_ylabel("objective Φ (mm²)")
    ax2 = ax.twinx()
    ax2.plot(its, [h["rms_mm"] for h in history], "b--")
    ax2.set_ylabel("RMS surface distance (mm)", color="b")
    ax.set_title("convergence", fontsize=10)
    for label in history[0]["E"]:
        values = [h["E"][label] for h in history]
        if max(values) != min(values) or int(label) in organs:
            sd = _by_label(E_sd, label)
            final = f" {values[-1]:.3g} ± {sd:.2g} kPa" if sd is not None else f" {values[-1]:.3g} kPa"
            ax_E.plot(its, values, label=_name(label, names) + final)
    ax_E.set_xlabel("iteration")
    ax_E.set_ylabel("E (kPa)")
    if ax_E.lines:
        ax_E.legend(fontsize=8)


# --- the sheet ----------------------------------------------------------------------------

def _rows(reg, planes):
    """The before and after rows: per plane the shown pixels (intensities, else labels) and
    the labels whose shown organ is outlined in blue.  Before: the moving image at the
    reference's physical points (identity); after: the warped image, on the reference grid."""
    rows = []
    for name, image, labels in (("before", reg.moving_image, reg.moving_on_reference),
                                ("after", reg.warped_image, reg.warped_labels)):
        lab = {sp.plane: sample(labels, sp, labels=True) for sp in planes}
        pix = lab if image is None else {sp.plane: sample(image, sp) for sp in planes}
        rows.append(dict(name=name, labels=lab, pixels=pix, intensity=image is not None))
    return rows


def body_window(pixels, labels, background=0):
    """One intensity window for slices of intensities (a list of arrays) and their labels (a
    list of arrays alike): the percentiles of the intensities inside the body (labels other
    than `background`), so that the air around it does not widen the window, or of all of
    them when no label reaches the slices (background None: of all of them; when the
    tissue is label 0 nothing is background)."""
    if background is None:
        values = np.concatenate([p.ravel() for p in pixels])
    else:
        values = np.concatenate([p[l != background] for p, l in zip(pixels, labels)])
    if not np.isfinite(values).any():
        values = np.concatenate([p.ravel() for p in pixels])
    return intensity_window(values)


def _window(rows, tissue=None):
    """The window of both rows (the same, so that before and after compare), None without
    intensities; label 0 is background unless it is the tissue."""
    rows = [r for r in rows if r["intensity"]]
    if not rows:
        return None
    return body_window([r["pixels"][p] for r in rows for p in r["pixels"]],
                       [r["labels"][p] for r in rows for p in r["pixels"]], None if tissue == 0 else 0)


def write_qa_report(path, reg, title=""):
    """Write the QA sheet of an image registration (a PNG) to path.

    reg: an ImageRegistration, or anything with its attributes: moving_image (or None),
    moving_on_reference, warped_image (or None), warped_labels, reference_labels, field,
    organs, label_names (or None), history, E, E_sd (or None), estimated, summary, mesh
    (points, tets) and displacement (moving -> reference, per node)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure list

    names = reg.label_names or {}
    organs = tuple(int(o) for o in reg.organs)
    shown = shown_organ(organs, names)
    grid = display_grid(reg.reference_labels)
    centre = organ_centre(reg.reference_labels, shown)
    planes = [slice_plane(grid, plane, centre) for plane in PLANES]
    reference = {sp.plane: sample(reg.reference_labels, sp, labels=True) for sp in planes}
    rows = _rows(reg, planes)
    window = _window(rows, (reg.summary or {}).get("tissue_label"))
    inverted = inverted_element_centroids(reg.mesh.points, reg.mesh.tets, reg.displacement)

    fig = Figure(figsize=FIGSIZE)
    panels = fig.add_gridspec(3, 4, width_ratios=[1, 1, 1, 1.25])
    for r, row in enumerate(rows):
        for c, sp in enumerate(planes):
            _anatomy_panel(fig.add_subplot(panels[r, c]), sp, row, reference, organs, shown,
                           window if row["intensity"] else None)
    axial, _, sagittal = planes
    magnitude, det = field_slices(reg.field, axial)
    _magnitude_panel(fig, fig.add_subplot(panels[2, 0]), axial, magnitude)
    _jacobian_panel(fig, fig.add_subplot(panels[2, 1]), axial, det, inverted)
    _jacobian_panel(fig, fig.add_subplot(panels[2, 2]), sagittal, field_slices(reg.field, sagittal)[1], inverted)
    _text_panel(fig.add_subplot(panels[0, 3]), summary_lines(reg, names))
    _convergence_panels(fig.add_subplot(panels[1, 3]), fig.add_subplot(panels[2, 3]), reg.history, organs, names,
                        reg.E_sd)
    window_text = f"window {window[0]:.4g}..{window[1]:.4g}" if window else "labels"
    fig.suptitle(_safe(title) or f"taoreg QA: red = reference organs, blue = moving {_name(shown, names)} "
                                 f"({window_text}; D: reference -> moving, mm)", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
