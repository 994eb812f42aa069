"""The panels of report.png, drawn on matplotlib axes: the anatomy with the organs' contours,
|D| and det(I + grad D) of the field, the numbers, the convergence; and the text helpers
that keep a label name as it is (matplotlib would read '$' as mathtext).

Conventions: panels are slices (imaging.slices) in physical space, mm, LPS, drawn with
imshow(origin="upper") over the slice's extent; D maps the reference point y to the moving
point y + D(y).  Nothing here imports matplotlib at module level (imaging.report does, when
it draws).
"""
import numpy as np

from ..labels import label_name
from .slices import PLANES


def safe(text):
    """Text that matplotlib draws as it is: an unescaped '$' would start mathtext, and a label
    name such as '$x$' (or a lone '$') would be rendered as a formula or refused."""
    return str(text).replace("$", r"\$")


def name_of(label, names):
    return safe(label_name(label, names))


def cell(label, names, width):
    """The label's name cut and padded to width characters (counted before escaping, as drawn)."""
    return safe(f"{label_name(label, names)[:width]:<{width}}")


def by_label(mapping, label):
    """mapping[label] whether its keys are ints or the strings JSON made of them; None if absent."""
    if not mapping:
        return None
    for key in (int(label), str(int(label))):
        if key in mapping:
            return mapping[key]
    return None


def counted(n, noun):
    """'0 inverted elements', '1 inverted element'."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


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


def anatomy_panel(ax, sp, row, reference, organs, shown, window):
    _image(ax, sp, row["pixels"][sp.plane], window)
    _contours(ax, sp, reference[sp.plane], organs, "red", 1.0)
    _contours(ax, sp, row["labels"][sp.plane], [shown], "deepskyblue", 1.3)
    _finish(ax, sp, f"{row['name']}: {sp.title}")


def magnitude_panel(fig, ax, sp, magnitude):
    im = ax.imshow(magnitude, cmap="viridis", vmin=0, extent=sp.extent, origin="upper", interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="|D| (mm)")
    _finish(ax, sp, f"|D|, {sp.title}")


def jacobian_panel(fig, ax, sp, det, inverted):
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
    what = counted(len(inverted), "inverted element")
    if len(inverted):
        what += f" ({len(h)} marked x near this slice)"
    _finish(ax, sp, f"det(I + grad D), {sp.title}\n{what}")


def text_panel(ax, lines):
    ax.axis("off")
    step = min(0.055, 1.0 / max(len(lines), 1))
    for i, (text, color) in enumerate(lines):
        ax.text(0.0, 1.0 - i * step, text, transform=ax.transAxes, va="top", ha="left", family="monospace",
                fontsize=9, color=color)
    ax.set_title("numbers", fontsize=10)


def convergence_panels(ax, ax_E, history, organs, names, E_sd):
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
            sd = by_label(E_sd, label)
            final = f" {values[-1]:.3g} ± {sd:.2g} kPa" if sd is not None and np.isfinite(sd) else f" {values[-1]:.3g} kPa"
            ax_E.plot(its, values, label=name_of(label, names) + final)
    ax_E.set_xlabel("iteration")
    ax_E.set_ylabel("E (kPa)")
    if ax_E.lines:
        ax_E.legend(fontsize=8)
