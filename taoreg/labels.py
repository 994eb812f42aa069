"""Region labels: their display names, checks of label arguments, and values given per label.

A per-label mapping ("labelmap") is a dict {label: value} whose key None holds the value of
every label not listed, e.g. {None: 10.0, 3: 30.0}.  Names of labels ({2: "prostate"}) are
only for messages and reports.
"""
import numpy as np

from .errors import InputError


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
