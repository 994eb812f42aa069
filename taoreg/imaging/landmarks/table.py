"""CSV landmark files: a header naming the columns x, y, z (physical mm, LPS), any other
columns kept as text."""
import csv
import math
import os

import numpy as np

from ...errors import InputError
from ...output import write_atomically


def read_csv(path):
    """Landmarks from a CSV file with a header holding columns x, y, z (physical mm, LPS),
    in any order and any case; other columns (e.g. name) are kept.

    Returns (points (k, 3), extra): extra is a list with, for each landmark, a dict of its
    other columns (header name -> text).  Blank lines and lines starting with # are skipped.
    """
    where = f"landmark file {path}"
    if not os.path.isfile(path):
        raise InputError(f"{where} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = [(n, row) for n, row in _csv_rows(fh)]
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a text CSV file") from None
    except csv.Error as exc:
        raise InputError(f"{where}: malformed CSV ({exc})") from None
    if not rows:
        raise InputError(f"{where} is empty; it needs a header line x,y,z and one line per landmark")
    line, header = rows[0]
    names = [h.strip() for h in header]
    lower = [h.lower() for h in names]
    if all(_is_number(h) for h in names):
        raise InputError(f"{where}: the first line must be a header naming the columns x,y,z "
                         f"(found numbers: {','.join(names)})")
    dup = sorted({h for h in lower if lower.count(h) > 1})
    if dup:
        raise InputError(f"{where}: column {dup[0]!r} appears more than once in the header")
    missing = [c for c in "xyz" if c not in lower]
    if missing:
        raise InputError(f"{where}: the header has no column {', '.join(missing)}; it must name "
                         f"columns x,y,z (found: {','.join(names)})")
    cols = [lower.index(c) for c in "xyz"]
    others = [i for i in range(len(names)) if i not in cols]
    if len(rows) == 1:
        raise InputError(f"{where} has a header but no landmarks")
    points = np.empty((len(rows) - 1, 3))
    extra = []
    for r, (line, row) in enumerate(rows[1:]):
        if len(row) != len(names):
            raise InputError(f"{where}, line {line}: {len(row)} fields, but the header has "
                             f"{len(names)}")
        for c, i in enumerate(cols):
            text = row[i].strip()
            try:
                v = float(text)
            except ValueError:
                raise InputError(f"{where}, line {line}: {'xyz'[c]} value {text!r} is not a "
                                 f"number") from None
            if not math.isfinite(v):
                raise InputError(f"{where}, line {line}: {'xyz'[c]} value {text!r} is not finite")
            points[r, c] = v
        extra.append({names[i]: row[i].strip() for i in others})
    return points, extra


def _csv_rows(fh):
    reader = csv.reader(fh)
    for row in reader:
        if not row or all(not f.strip() for f in row) or row[0].lstrip().startswith("#"):
            continue
        yield reader.line_num, row


def _is_number(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def write_table(path, header, rows):
    """Write a CSV table (header: column names; rows: lists of values, floats written with
    digits enough to read back the same doubles), atomically."""
    def cell(v):
        return repr(float(v)) if isinstance(v, (float, np.floating)) else str(v)

    def write(tmp):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(header)
            for row in rows:
                w.writerow([cell(v) for v in row])

    write_atomically(path, ".csv", write)


def write_csv(path, points, extra):
    """Landmarks as CSV: x, y, z, then their other columns (the union of extra's keys, in
    order of appearance; empty where a landmark has none)."""
    others = list(dict.fromkeys(k for row in extra for k in row if k.lower() not in ("x", "y", "z")))
    write_table(path, ["x", "y", "z"] + others,
                [[float(v) for v in p] + [row.get(k, "") for k in others] for p, row in zip(points, extra)])
