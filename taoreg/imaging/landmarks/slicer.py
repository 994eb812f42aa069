"""3D Slicer's markups: the point list files `.fcsv` (CSV behind `#` header lines) and
`.mrk.json` (the markups JSON schema).

Both may hold RAS or LPS coordinates (the file says which; an `.fcsv` that does not is
RAS, Slicer's convention before 4.11); points are returned in LPS mm, and written in LPS
with the coordinate system stated.  Every column or control-point field other than the
position is kept as text (fcsv) or JSON value (mrk.json) and written back unchanged; so
are a .mrk.json file's own fields and each markup's (`@schema`, its name, display,
measurements, ...: Rows.file_fields), its points going back to the markups they came from.
"""
import csv
import json
import math
import os

import numpy as np

from ...errors import InputError
from ...output import write_atomically

# the columns of Slicer's fcsv files since 4.6, assumed when a file does not list them
FCSV_COLUMNS = ["id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc",
                "associatedNodeID"]
# how Slicer names the coordinate systems (numbers in files of Slicer < 4.11)
SYSTEMS = {"ras": "RAS", "0": "RAS", "lps": "LPS", "1": "LPS"}
RAS_TO_LPS = np.array([-1.0, -1.0, 1.0])  # its own inverse


class Rows(list):
    """The other fields of a file's landmarks, one dict per landmark (a list), and in
    file_fields the file's own fields (a .mrk.json's: {"document": its fields but `markups`,
    "markups": [(a markup's fields but its control points, how many points it holds)]}),
    which write_mrk_json writes back; None for a file without."""

    def __init__(self, rows=(), file_fields=None):
        super().__init__(rows)
        self.file_fields = file_fields


def _system(text, where):
    system = SYSTEMS.get(str(text).strip().lower())
    if system is None:
        raise InputError(f"{where}: coordinate system {text!r} is not RAS or LPS (voxel indices are not read)")
    return system


def _finite(values, where, what):
    shown = repr(values)[:60]
    if not isinstance(values, (list, tuple)):
        raise InputError(f"{where}: {what} {shown} is not three numbers")
    try:
        p = [float(v) for v in values]
    except (TypeError, ValueError):
        raise InputError(f"{where}: {what} {shown} is not three numbers") from None
    if len(p) != 3 or not all(math.isfinite(v) for v in p):
        raise InputError(f"{where}: {what} {shown} is not three finite numbers")
    return p


def read_fcsv(path):
    """(points (k, 3) LPS, extra): a Slicer .fcsv file; extra holds each point's other
    columns (id, label, desc, ...)."""
    where = f"landmark file {path}"
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            text = fh.read()
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a text .fcsv file") from None
    columns, system = FCSV_COLUMNS, "RAS"
    lines = text.splitlines(keepends=True)
    for n, line in enumerate(lines, 1):
        if line.startswith("#"):
            key, _, value = line[1:].partition("=")
            key = key.strip().lower()
            if key == "coordinatesystem":
                system = _system(value, f"{where}, line {n}")
            elif key == "columns":
                columns = [c.strip() for c in value.split(",")]
    # the rows by the csv module, over the text without its '#' lines: a quoted description
    # may hold a newline
    numbered = [(n, line) for n, line in enumerate(lines, 1) if not line.startswith("#")]
    reader = csv.reader(line for _, line in numbered)
    body = []
    try:
        for row in reader:
            if row and any(f.strip() for f in row):
                body.append((numbered[reader.line_num - 1][0], row))
    except csv.Error as exc:
        raise InputError(f"{where}: malformed ({exc})") from None
    missing = [c for c in "xyz" if c not in columns]
    if missing:
        raise InputError(f"{where}: its '# columns =' line has no column {', '.join(missing)}")
    if not body:
        raise InputError(f"{where} holds no point")
    cols = [columns.index(c) for c in "xyz"]
    points, extra = [], []
    for n, row in body:
        if len(row) != len(columns):
            raise InputError(f"{where}, line {n}: {len(row)} fields, but the columns are {len(columns)}")
        points.append(_finite([row[i] for i in cols], f"{where}, line {n}", "position"))
        extra.append({c: row[i] for i, c in enumerate(columns) if i not in cols})
    p = np.array(points)
    return (p * RAS_TO_LPS if system == "RAS" else p), extra


def write_fcsv(path, points, extra):
    """Points (k, 3, LPS) as a Slicer .fcsv file in LPS; extra: each point's other columns
    (Slicer's defaults where a column is missing: visible, unselected, unlocked, labels
    F-1, F-2, ...)."""
    def default(k, column):
        return {"id": str(k + 1), "ow": "0", "ox": "0", "oy": "0", "oz": "1", "vis": "1", "sel": "1", "lock": "0",
                "label": f"F-{k + 1}"}.get(column, "")

    def write(tmp):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            fh.write("# Markups fiducial file version = 4.11\n# CoordinateSystem = LPS\n")
            columns = FCSV_COLUMNS + list(dict.fromkeys(c for row in extra for c in row if c not in FCSV_COLUMNS))
            fh.write("# columns = " + ",".join(columns) + "\n")
            w = csv.writer(fh, lineterminator="\n")
            for k, (p, row) in enumerate(zip(points, extra)):
                values = dict(zip("xyz", (repr(float(v)) for v in p)))
                w.writerow([values[c] if c in values else row.get(c, default(k, c)) for c in columns])

    write_atomically(path, ".fcsv", write)


def read_mrk_json(path):
    """(points (k, 3) LPS, extra): the control points of every markup of a Slicer
    .mrk.json file; extra holds each point's fields other than its position."""
    where = f"landmark file {path}"
    try:
        with open(path, encoding="utf-8-sig") as fh:
            doc = json.load(fh)
    except UnicodeDecodeError:
        raise InputError(f"{where} is not a text .mrk.json file") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{where}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    markups = doc.get("markups") if isinstance(doc, dict) else None
    if not isinstance(markups, list):
        raise InputError(f"{where}: no 'markups' list (is it a 3D Slicer markups file?)")
    points, extra = [], Rows(file_fields={"document": {k: v for k, v in doc.items() if k != "markups"},
                                          "markups": []})
    for m, markup in enumerate(markups):
        here = f"{where}, markup {m + 1}"
        if not isinstance(markup, dict):
            raise InputError(f"{here} is not a markup (a JSON object)")
        system = _system(markup.get("coordinateSystem", "LPS"), here)
        control = markup.get("controlPoints") or []
        if not isinstance(control, list):
            raise InputError(f"{here}: 'controlPoints' is not a list")
        extra.file_fields["markups"].append(({k: v for k, v in markup.items() if k != "controlPoints"}, len(control)))
        for c, cp in enumerate(control):
            if not isinstance(cp, dict):
                raise InputError(f"{here}, control point {c + 1} is not a JSON object")
            name = f"{here}, control point {cp.get('label') or c + 1}"
            status = cp.get("positionStatus", "defined")
            if "position" not in cp or cp["position"] == "" or status != "defined":
                # Slicer writes unplaced points (a template's skipped ones) with position ""
                raise InputError(f"{name} is not placed (positionStatus {status}): place or delete it in "
                                 f"3D Slicer (landmarks pair by order)")
            p = _finite(cp["position"], name, "position")
            points.append(p if system == "LPS" else list(np.array(p) * RAS_TO_LPS))
            row = {k: v for k, v in cp.items() if k != "position"}
            if system == "RAS" and _is_matrix(row.get("orientation")):
                # the orientation's columns are directions: RAS -> LPS negates the x and y rows
                row["orientation"] = [-v if i < 6 else v for i, v in enumerate(row["orientation"])]
            extra.append(row)
    if not points:
        raise InputError(f"{where} holds no control point")
    return np.array(points), extra


def _is_matrix(value):
    return isinstance(value, list) and len(value) == 9 and all(isinstance(v, (int, float)) for v in value)


SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/"
          "markups-schema-v1.0.3.json#")


def write_mrk_json(path, points, extra):
    """Points (k, 3, LPS) as a Slicer .mrk.json point list in LPS; extra: each point's other
    fields (id, label, description, ...), kept as they are; with a read file's fields
    (Rows.file_fields, for as many points), the file's and its markups' fields too."""
    control = []
    for k, (p, row) in enumerate(zip(points, extra)):
        cp = {"id": str(k + 1), "label": f"F-{k + 1}", "positionStatus": "defined"}
        cp.update({key: value for key, value in row.items() if key != "position"})
        cp["position"] = [float(v) for v in p]
        control.append(cp)
    doc = {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "coordinateSystem": "LPS", "coordinateUnits": "mm",
                                           "controlPoints": control}]}
    kept = getattr(extra, "file_fields", None)
    if kept and sum(n for _, n in kept["markups"]) == len(control):
        doc, start = dict(kept["document"], markups=[]), 0
        for fields, n in kept["markups"]:
            doc["markups"].append(dict(fields, coordinateSystem="LPS", controlPoints=control[start:start + n]))
            start += n

    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")

    write_atomically(path, ".json", write)


def is_mrk_json(path):
    return os.fspath(path).lower().endswith(".mrk.json")
