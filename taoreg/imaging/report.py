"""report.png: the seed's Fig. 1 (moving image before and after, reference organ contours in
red, the moving prostate contour in blue) beside the convergence of the objective and of E."""
import numpy as np
import SimpleITK as sitk

from ..labels import label_name


def _slices(array, index):
    """Axial (constant z) and sagittal (constant x) slices of an image array [z, y, x]."""
    i, _, k = index
    return array[k], array[:, :, i]


def _extent(image, plane):
    sx, sy, sz = image.GetSpacing()
    nx, ny, nz = image.GetSize()
    if plane == "axial":
        return (0, nx * sx, ny * sy, 0)
    return (0, ny * sy, 0, nz * sz)  # sagittal: y across, z up


def shown_organ(organs, names):
    """The organ drawn in blue: the one named prostate, else the first."""
    for organ in organs:
        if names.get(organ, "").lower() == "prostate":
            return organ
    return organs[0]


def _slice_panel(ax, img, labels, ref, centre, plane, label, organs, prostate):
    """One slice of an image with the reference organs' contours (red) and the prostate's
    of the labels drawn (blue)."""
    import SimpleITK as sitk

    # views, not copies: only two slices of each volume are drawn
    img_a, labels_a = sitk.GetArrayViewFromImage(img), sitk.GetArrayViewFromImage(labels)
    pick = 0 if plane == "axial" else 1
    ext = _extent(img, plane)
    origin = "upper" if plane == "axial" else "lower"
    ax.imshow(_slices(img_a, centre)[pick], cmap="gray", vmin=-200, vmax=250, extent=ext, origin=origin,
              aspect="equal")
    ref_s = _slices(ref, centre)[pick]
    mov_s = _slices(labels_a, centre)[pick]
    for organ in organs:
        if np.any(ref_s == organ):  # an organ may miss the slice
            ax.contour((ref_s == organ).astype(float), [0.5], colors="red", linewidths=1.0, extent=ext, origin=origin)
    if np.any(mov_s == prostate):
        ax.contour((mov_s == prostate).astype(float), [0.5], colors="deepskyblue", linewidths=1.2, extent=ext,
                   origin=origin)
    ax.set_title(f"{plane}, {label} registration")
    ax.set_xticks([])
    ax.set_yticks([])


def _convergence_panels(ax, ax_E, history, organs, names, E_sd):
    """Phi and the RMS surface distance per iteration, and E of the estimated organs (the
    final value with its standard deviation in the legend)."""
    its = np.arange(len(history))
    ax.semilogy(its, [max(h["objective"], 1e-12) for h in history], "k-")
    ax.set_ylabel("objective Φ (mm²)")
    ax2 = ax.twinx()
    ax2.plot(its, [h["rms_mm"] for h in history], "b--")
    ax2.set_ylabel("RMS surface distance (mm)", color="b")
    ax.set_title("convergence")
    for label in history[0]["E"]:
        values = [h["E"][label] for h in history]
        if max(values) != min(values) or int(label) in organs:
            sd = E_sd.get(int(label))
            final = f" {values[-1]:.3g} ± {sd:.2g} kPa" if sd is not None else ""
            ax_E.plot(its, values, label=label_name(label, names) + final)
    ax_E.set_xlabel("iteration")
    ax_E.set_ylabel("E (kPa)")
    ax_E.legend(fontsize=8)


def write_report(path, moving_image, warped_image, reference_labels, moving_labels, warped_labels,
                 prostate, organs, history, names=None, title="", E_sd=None):
    """Write the figure.  history: the optimizer's list of iteration records; E_sd: {label:
    standard deviation (kPa)} of the estimated moduli, shown with their final values."""
    import matplotlib

    matplotlib.use("Agg")  # no screen on the machines that make reports
    import matplotlib.pyplot as plt

    names = names or {}
    ref = sitk.GetArrayViewFromImage(reference_labels)
    zz, yy, xx = np.nonzero(ref == prostate)
    if len(xx) == 0:
        zz, yy, xx = (np.array([s // 2]) for s in ref.shape)
    centre = (int(np.median(xx)), int(np.median(yy)), int(np.median(zz)))
    fig = plt.figure(figsize=(15, 8.5))
    grid = fig.add_gridspec(2, 3, width_ratios=[1, 1, 1.1])
    panels = [("before", moving_image, moving_labels), ("after", warped_image, warped_labels)]
    for col, (label, img, labels) in enumerate(panels):
        for row, plane in enumerate(("axial", "sagittal")):
            _slice_panel(fig.add_subplot(grid[row, col]), img, labels, ref, centre, plane, label, organs, prostate)
    if history:
        _convergence_panels(fig.add_subplot(grid[0, 2]), fig.add_subplot(grid[1, 2]), history, organs, names,
                            E_sd or {})
    fig.suptitle(title or "taoreg: red = reference organs, blue = moving prostate", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
