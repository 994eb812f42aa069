"""Whether an estimated material parameter is determined by the data: the one rule, used by
the console, summary.json, the report and the refit (taoreg.inverse.register).

An estimate (E in kPa, or a Poisson ratio) with its standard deviation sd
(taoreg.inverse.summary.E_uncertainty) is *determined by these data* when both hold:

- it is not at a bound: E farther than BOUND_LOG_RTOL in log E from E_min and E_max (E
  within about 1% of a bound is at it); a Poisson ratio farther than NU_BOUND_SHARE of its
  range from poisson_min and poisson_max (poisson_min may be 0, which has no log).  At a
  bound the data pushed it there: the bound, not the data, gives its value;
- its sd is finite and below SD_FRACTION times the value (a coefficient of variation below
  1: the data tell it from zero).  The report's "not identifiable" is this rule.

reason() gives None for a determined estimate, else the reason in words, e.g. "at the lower
bound 0.1 kPa" or "sd 12 ≥ E 8 kPa".  Material entries are those of
taoreg.inverse.parameters.ParameterSpace.materials: (region index, "E" or "nu").
"""
import math

BOUND_LOG_RTOL = 0.01  # |log(E / bound)| at or below it: at the bound (about 1%)
NU_BOUND_SHARE = 0.01  # of poisson_max - poisson_min: a Poisson ratio this close to a bound is at it
SD_FRACTION = 1.0  # sd at or above this fraction of the value: not told from zero


def reason(value, sd, lo=None, hi=None, kind="E"):
    """None when the estimate `value` (kind "E": kPa; "nu": a Poisson ratio) with standard
    deviation sd within the bounds [lo, hi] (None: unknown, not checked) is determined by
    the data; else why not, in words."""
    unit = " kPa" if kind == "E" else ""
    if value is None or not math.isfinite(value):
        return f"no finite {kind}"
    for side, bound in (("lower", lo), ("upper", hi)):
        if bound is not None and _at(value, bound, lo, hi, kind):
            return f"at the {side} bound {bound:.3g}{unit}"
    if sd is None or not math.isfinite(sd):
        return "no finite standard deviation"
    if sd >= SD_FRACTION * abs(value):
        return f"sd {sd:.2g} ≥ {kind} {value:.3g}{unit}" if SD_FRACTION == 1 else \
            f"sd {sd:.2g} ≥ {SD_FRACTION:g} × {kind} {value:.3g}{unit}"
    return None


def _at(value, bound, lo, hi, kind):
    if kind == "E":
        return value <= 0 or bound <= 0 or abs(math.log(value / bound)) <= BOUND_LOG_RTOL
    span = (hi - lo) if lo is not None and hi is not None else 1.0
    return abs(value - bound) <= NU_BOUND_SHARE * span


def material_reasons(params, E, nu, sd):
    """Per material entry of params (a ParameterSpace), the reason it is not determined
    (None: determined); E, nu: over params.labels (nu None: none estimated); sd: the
    entries' standard deviations (NaN for one held fixed)."""
    out = []
    for k, (r, kind) in enumerate(params.materials):
        if kind == "E":
            out.append(reason(float(E[r]), float(sd[k]), float(params.E_min[r]), float(params.E_max[r])))
        else:
            out.append(reason(float(nu[r]), float(sd[k]), params.nu_min, params.nu_max, kind="nu"))
    return out


def estimate_text(name, value, sd, why, kind="E", held=None):
    """The console's words for one estimate: "prostate 28.5 ± 1.5 kPa", or "bladder not
    determined by these data (at the lower bound 0.1 kPa)"; held: the value it was then
    held at (the refit), said after it."""
    unit = " kPa" if kind == "E" else ""
    fmt = ".4g" if kind == "E" else ".3f"
    if why is None:
        return f"{name} {value:{fmt}} ± {sd:.2g}{unit}"
    kept = f", held at {held:{fmt}}{unit}" if held is not None else ""
    return f"{name} not determined by these data ({why}){kept}"


# What a registration does with an estimate found undetermined at the end of its fit
# (RegistrationSettings.undetermined): "report" says so; "refit" leaves it out, held at its
# E0 (or nu0), and restarts the fit over the rest, at most REFIT_ROUNDS times.
UNDETERMINED = ("report", "refit")
REFIT_ROUNDS = 2
