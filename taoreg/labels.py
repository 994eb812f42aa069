"""Region labels: their display names, checks of label arguments, and values given per label.

A per-label mapping ("labelmap") is a dict {label: value} whose key None holds the value of
every label not listed, e.g. {None: 10.0, 3: 30.0}.  Names of labels ({2: "prostate"}) are
only for messages and reports.

The settings dataclasses check their fields with the check_* functions here: the type and
the range of a number, a list of labels, a labelmap, label names; each raises an
InputError naming the field (collective: the values are the same on every rank).
"""
import math
from numbers import Integral, Real

import numpy as np

from .errors import InputError

# Labels are 32-bit integers (meshes' region ids, PETSc's integers).
LABEL_MAX = 2**31 - 1


def _error(message):
    return InputError(message, collective=True)


def _shown(value, limit=40):
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _is_int(value):
    return isinstance(value, (Integral, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_real(value):
    return isinstance(value, (Real, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _range_text(low, high, low_open, high_open, integer):
    """How a message says a range: 'a positive number', 'a whole number of at least 1', 'in (0, 1]'."""
    kind = "whole number" if integer else "number"
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if low == 0 and high is None:
        return f"a {'positive' if low_open else 'non-negative'} {kind}"
    if low is not None:
        return f"a {kind} {'above' if low_open else 'of at least'} {low:g}"
    if high is not None:
        return f"a {kind} {'below' if high_open else 'of at most'} {high:g}"
    return f"a {kind}"


def check_number(value, what, low=None, high=None, low_open=False, high_open=False, integer=False, none=False):
    """value as a float (integer: an int), finite and within the bounds (open or closed);
    None when none allows it.  Anything else is an InputError naming `what`."""
    if value is None and none:
        return None
    text = _range_text(low, high, low_open, high_open, integer)
    if not (_is_int(value) if integer else _is_real(value)):
        kind = "whole number" if integer else "number"
        wanted = text if text.startswith("a ") else f"a {kind} {text}"
        raise _error(f"`{what}` must be {wanted} (got {_shown(value)})")
    x = int(value) if integer else float(value)
    if integer and abs(x) > LABEL_MAX:
        raise _error(f"`{what}`: {x} is too large (PETSc's integers are 32-bit)")
    bad = (not integer and not math.isfinite(x)) or \
        (low is not None and (x <= low if low_open else x < low)) or \
        (high is not None and (x >= high if high_open else x > high))
    if bad:
        raise _error(f"`{what}` must be {text} (got {_shown(value)})")
    return x


def check_flag(value, what, none=False):
    """value as a bool (True, False, or None when none allows it), or an InputError naming `what`."""
    if value is None and none:
        return None
    if not isinstance(value, (bool, np.bool_)):
        raise _error(f"`{what}` must be True or False (got {_shown(value)})")
    return bool(value)


def check_label_value(value, what):
    """A region label: an integer from 0 to LABEL_MAX, or an InputError naming `what`."""
    if not _is_int(value) or not 0 <= int(value) <= LABEL_MAX:
        raise _error(f"`{what}`: {_shown(value)} is not a label (an integer from 0 to {LABEL_MAX})")
    return int(value)


def check_label_list(value, what, none=False):
    """A label or a list of labels as a tuple of ints (None when none allows it), or an
    InputError naming `what`."""
    if value is None:
        if none:
            return None
        value = ()
    if _is_int(value):
        value = (value,)
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
        raise _error(f"`{what}` must be a label or a list of labels (got {_shown(value)})")
    return tuple(check_label_value(v, what) for v in value)


def check_labelmap(value, what, low=None, high=None, low_open=False, high_open=False):
    """A labelmap {label or None: number} (a number alone: {None: number}) with finite values
    within the bounds, as {int or None: float}; or an InputError naming `what` and the label."""
    if _is_real(value):
        value = {None: value}
    if not isinstance(value, dict):
        raise _error(f"`{what}` must be a number or {{label: number}}, None the key of every other label "
                     f"(got {_shown(value)})")
    out = {}
    for label, v in value.items():
        key = None if label is None else check_label_value(label, what)
        where = "the default" if key is None else f"label {key}"
        if not _is_real(v) or not math.isfinite(float(v)):
            raise _error(f"`{what}`: the value of {where} must be a finite number (got {_shown(v)})")
        v = float(v)
        if (low is not None and (v <= low if low_open else v < low)) or \
                (high is not None and (v >= high if high_open else v > high)):
            lo = "" if low is None else f"{low:g} {'<' if low_open else '<='} "
            hi = "" if high is None else f" {'<' if high_open else '<='} {high:g}"
            at = "(the default)" if key is None else f"for label {key}"
            raise _error(f"`{what}`: {v:g} {at} is out of range ({lo}value{hi})")
        out[key] = v
    return out


def check_names(value, what):
    """Label names {label: name} as {int: str}, or an InputError naming `what`."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _error(f"`{what}` must be {{label: name}} (got {_shown(value)})")
    out = {}
    for label, name in value.items():
        if not isinstance(name, str):
            raise _error(f"`{what}`: the name of label {_shown(label)} must be text (got {_shown(name)})")
        out[check_label_value(label, what)] = name
    return out


def check_regions(regions, given, source, names=None):
    """Refuse labels that are not regions of a mesh: given is [(parameter, labels)], labels an
    iterable of labels (a labelmap's None key, the value of every other label, is skipped);
    source names the mesh.  Rank 0 (where the mesh is)."""
    present = sorted(int(r) for r in regions)
    for what, labels in given:
        for label in labels or ():
            if label is not None and int(label) not in present:
                raise InputError(f"`{what}`: label {label_text(label, names or {})} is not a region of the mesh "
                                 f"{source} (regions: {', '.join(map(str, present))})")


def label_name(label, names):
    """'bladder' when the label has a name, else '2': how progress lines show a region."""
    label = int(label)
    return str(names.get(label, label))


def label_text(label, names):
    """'2 (bladder)' when the label has a name, else '2': how messages name a region."""
    label = int(label)
    return f"{label} ({names[label]})" if label in names else str(label)


def check_label(value, what, zero=False):
    """A positive integer label (zero=True: or 0, which the tissue may be), or an
    InputError naming `what`."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < (0 if zero else 1):
        raise InputError(f"{what} must be a {'non-negative' if zero else 'positive'} integer label (got {value!r})")
    return int(value)


def check_labels(labels, where):
    """A label or a list of them -> a list of distinct positive integer labels, in order."""
    if isinstance(labels, (int, np.integer)):
        labels = [labels]
    labels = list(labels)
    if not labels:
        raise InputError(f"{where}: no labels given")
    out = []
    for lab in labels:
        lab = check_label(lab, "label")
        if lab not in out:
            out.append(lab)
    return out


def lookup(mapping, label, what):
    """The value of a labelmap for one label: its own entry, else the default (None key)."""
    if label in mapping:
        return mapping[label]
    if None in mapping:
        return mapping[None]
    raise InputError(f"`{what}`: no value for label {label} and no default value")


def lookup_or_none(mapping, label):
    """The value of a labelmap for one label (None: the default), or None when it has none."""
    if label in mapping:
        return mapping[label]
    return mapping.get(None)


def region_values(labels, mapping, what, low=None, high=None, low_open=True, high_open=True):
    """One value per label of `labels` from a labelmap, checked against open/closed bounds.

    `what` is the name of the parameter the mapping came from, for the messages."""
    out = np.array([lookup(mapping, int(l), what) for l in labels], dtype=np.float64)
    for l, v in zip(labels, out):
        bad_low = low is not None and (v <= low if low_open else v < low)
        bad_high = high is not None and (v >= high if high_open else v > high)
        if bad_low or bad_high:
            lo = "" if low is None else f"{low} {'<' if low_open else '<='} "
            hi = "" if high is None else f" {'<' if high_open else '<='} {high}"
            raise InputError(f"`{what}`: {v:g} for label {l} is out of range ({lo}value{hi})",
                             collective=True)
    return out
