"""report.png: a one-page quality-assurance sheet of an image registration: its layout and
its numbers (the panels are imaging.panels', the slices imaging.slices').

Conventions: coordinates are ITK's physical ones, in mm, LPS (x to the patient's left, y
posterior, z superior).  The displacement field D lives on the reference grid and maps the
reference point y to the moving point y + D(y) (reference -> moving); the mesh's nodal
displacement u runs the other way, moving -> reference (the node x goes to x + u(x)).  The
slices are drawn in physical space, never by array index, in the radiological convention
(imaging.slices).

The sheet (write_qa_report): the moving anatomy before (on the reference grid, identity) and
after (warped) registration in three planes through the centroid of the shown organ (the one
named prostate, else the first), with the reference organs' contours in red and the shown
organ's moving (warped) contour in blue; |D| and det(I + grad D) of the field with the
inverted elements of the FE map marked; the numbers (Dice, surface distances, E with its
standard deviation, the map's quality); and the optimizer's convergence.
"""
import numpy as np

from ..fem.element import deformation_jacobians
from ..inverse.determined import reason
from ..labels import label_name
from . import panels
from .panels import by_label, cell, counted, name_of, safe
from .slices import PLANES, display_grid, field_slices, organ_centre, sample, slice_plane

FIGSIZE = (20, 14)  # inches; 1600 x 1120 pixels at DPI
DPI = 80


def shown_organ(organs, names):
    """The organ drawn in blue: the one named prostate, else the first."""
    for organ in organs:
        if names.get(organ, "").lower() == "prostate":
            return organ
    return organs[0]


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


def identifiable(E, sd, label=None, summary=None):
    """Whether an estimated modulus is determined by the data, by the one rule
    (taoreg.inverse.determined): the summary's verdict when it has one (`undetermined`, made
    knowing the bounds), else the rule on E and sd alone (not at a bound is then not checked)."""
    verdict = (summary or {}).get("undetermined")
    if verdict is not None and label is not None:
        return str(int(label)) not in verdict
    return E is not None and reason(float(E), None if sd is None else float(sd)) is None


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
        lines.append((f"{cell(organ, names, width)}  {f(m.get('dice_before'), '.3f'):>6} -> "
                      f"{f(m.get('dice_after'), '.3f'):<6}       {f(m.get('surface_mean_mm_before'), '.2f'):>6} -> "
                      f"{f(m.get('surface_mean_mm_after'), '.2f')}", "black"))
    lines.append(("", "black"))
    if reg.estimated:
        lines.append(("E (kPa), estimated:", "black"))
    for label in reg.estimated:
        E = by_label(reg.E, label)
        sd = by_label(reg.E_sd, label)
        text = f"{cell(label, names, width)}  {f(E, '.3g')}"
        if reg.E_sd is None:
            lines.append((text + "  (no standard deviation computed)", "black"))
        elif identifiable(E, sd, label, s):
            lines.append((text + f" ± {sd:.2g}", "black"))
        else:
            shown = f" ± {sd:.2g}" if sd is not None and np.isfinite(sd) else ""
            lines.append((text + f"{shown}  not identifiable", "red"))
    fixed = [l for l in sorted(reg.E, key=int) if int(l) not in {int(e) for e in reg.estimated}]
    if fixed:
        lines.append(("E (kPa), given: " + ", ".join(f"{name_of(l, names)} {reg.E[l]:.3g}" for l in fixed), "black"))
    lines.append(("", "black"))
    mp = s.get("map") or {}
    inverted = mp.get("inverted_elements")
    count = "? inverted elements" if inverted is None else counted(inverted, "inverted element")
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
    cells = fig.add_gridspec(3, 4, width_ratios=[1, 1, 1, 1.25])
    for r, row in enumerate(rows):
        for c, sp in enumerate(planes):
            panels.anatomy_panel(fig.add_subplot(cells[r, c]), sp, row, reference, organs, shown,
                                 window if row["intensity"] else None)
    axial, _, sagittal = planes
    magnitude, det = field_slices(reg.field, axial)
    panels.magnitude_panel(fig, fig.add_subplot(cells[2, 0]), axial, magnitude)
    panels.jacobian_panel(fig, fig.add_subplot(cells[2, 1]), axial, det, inverted)
    panels.jacobian_panel(fig, fig.add_subplot(cells[2, 2]), sagittal, field_slices(reg.field, sagittal)[1],
                          inverted)
    panels.text_panel(fig.add_subplot(cells[0, 3]), summary_lines(reg, names))
    panels.convergence_panels(fig.add_subplot(cells[1, 3]), fig.add_subplot(cells[2, 3]), reg.history, organs,
                              names, reg.E_sd)
    window_text = f"window {window[0]:.4g}..{window[1]:.4g}" if window else "labels"
    fig.suptitle(safe(title) or f"taoreg QA: red = reference organs, blue = moving {name_of(shown, names)} "
                                f"({window_text}; D: reference -> moving, mm)", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
