"""The result files: mesh and fields in one self-describing HDF5 file with its XDMF (for
ParaView or meshio), surfaces as STL, the run's console as taoreg.log; and the check, before
a large file is started, that the disk and the file size limit leave room for it.

Lengths are in mm, moduli in kPa, forces in mN; coordinates are LPS (ITK's physical
coordinates); the displacement u(x) takes the node x of the moving mesh to x + u(x) (moving
-> reference).  Each file is written into a Staging's folder (taoreg.output.staging).  Rank 0
writes; nothing here is collective.
"""
import json
import os
import shutil
from dataclasses import dataclass, field
from xml.sax.saxutils import escape

import numpy as np

from ..errors import InputError
from .files import regular_sha256
from .staging import STAGING_NAME


def check_room(path, nbytes):
    """Refuse to start a file of about nbytes that the disk or the process's file size limit
    (ulimit -f) would cut: HDF5, cut short, fails at close in a way that then crashes the
    process at its exit (h5py raises RuntimeError, and the interpreter ends with SIGSEGV)."""
    import resource

    folder = os.path.dirname(os.path.abspath(path))
    staged = STAGING_NAME.match(os.path.basename(folder))
    if staged:  # a Staging: name the file where it will be
        path = os.path.join(os.path.dirname(folder), os.path.basename(path))
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and nbytes > limit:
        raise InputError(f"cannot write {path}: it needs about {megabytes(nbytes)} and the file size "
                         f"limit (ulimit -f) is {megabytes(limit)}")
    free = shutil.disk_usage(folder).free
    if nbytes > free:
        shown = os.path.dirname(path) if staged else folder
        raise InputError(f"cannot write {path}: it needs about {megabytes(nbytes)} and {shown} has "
                         f"{megabytes(free)} free")


def megabytes(n):
    """n bytes for a message: "1.1 MB", "0.05 MB" (two digits below 1 MB, never "0.0 MB")."""
    mb = n / 2**20
    return f"{mb:.1f} MB" if mb >= 1 else f"{mb:.2g} MB"


def hdf5_bytes(arrays):
    """An upper bound of the size of an HDF5 file of these arrays (their bytes, plus
    HDF5's metadata: a few kB per dataset and a 64 kB margin)."""
    return int(sum(np.asarray(a).nbytes + 4096 for a in arrays) * 1.05) + 2**16


# What the arrays of the result files hold, with their units and directions: the attribute
# `about` of each HDF5 dataset and an Information element of each XDMF attribute.
ABOUT = {
    "mesh/points": "node coordinates, mm, LPS (ITK's physical coordinates)",
    "mesh/tetrahedra": "node indices (0-based) of each tetrahedron, positively oriented",
    "displacement": "u(x), mm: the node x of the moving mesh goes to x + u(x) (moving -> reference)",
    "force": "nodal force, mN (1 kPa on 1 mm^2 is 1 mN)",
    "region": "region label of the tetrahedron (the label image's value)",
    "E": "Young's modulus of the tetrahedron, kPa",
}
UNITS = "lengths mm, moduli kPa, forces mN; coordinates LPS"
QUOTE = {'"': "&quot;"}  # escape()'s entities for an attribute value


def write_result(h5_path, xdmf_path, points, tets, point_data=None, cell_data=None, groups=None,
                 attrs=None, region_names=None):
    """Mesh and fields in one self-describing HDF5 file, and an XDMF file that lets ParaView
    (or meshio) open it: /mesh/{points,tetrahedra}, /point_data/NAME, /cell_data/NAME, plus
    any `groups` {group: {name: array}} and root attributes (and `units`); each dataset
    named in ABOUT says what it holds in its attribute `about` (the XDMF in a comment), and
    region_names {label: name} go to cell_data/region's attribute `names` (JSON) and to the
    XDMF as meshio's field_data."""
    import h5py

    point_data, cell_data = point_data or {}, cell_data or {}
    arrays = [points, tets, *point_data.values(), *cell_data.values(),
              *(v for g in (groups or {}).values() for v in g.values())]
    check_room(h5_path, hdf5_bytes(arrays))
    datasets = {"mesh/points": np.asarray(points, dtype=np.float64), "mesh/tetrahedra": np.asarray(tets, dtype=np.int64)}
    for kind, data in (("point_data", point_data), ("cell_data", cell_data)):
        datasets.update({f"{kind}/{name}": np.asarray(v) for name, v in data.items()})
    for group, data in (groups or {}).items():
        datasets.update({f"{group}/{name}": np.asarray(v) for name, v in data.items()})
    try:
        with h5py.File(h5_path, "w") as h5:
            for name, v in datasets.items():
                h5.create_dataset(name, data=v)
                field = name.split("/", 1)[1] if name.startswith(("point_data/", "cell_data/")) else name
                about = ABOUT.get(field)
                if about:
                    h5[name].attrs["about"] = about
            if region_names and "cell_data/region" in h5:
                h5["cell_data/region"].attrs["names"] = json.dumps({str(k): v for k, v in sorted(region_names.items())})
            h5.attrs["units"] = UNITS
            for k, v in (attrs or {}).items():
                h5.attrs[k] = v
        # read back: every dataset there, of its shape and values (h5py may swallow a write
        # error at close)
        with h5py.File(h5_path, "r") as h5:
            for name, v in datasets.items():
                if name not in h5 or h5[name].shape != v.shape or not _same(h5[name][()], v):
                    raise OSError(f"{name} does not read back")
    except (OSError, RuntimeError) as exc:
        raise InputError(f"cannot write {h5_path}: {str(exc).splitlines()[0] if str(exc) else 'write failed'}") from None
    _write_xdmf(xdmf_path, os.path.basename(h5_path), len(points), len(tets), point_data, cell_data, region_names)


def _same(a, b):
    """Equal arrays, NaN equal to NaN in floating-point ones."""
    return np.array_equal(a, b, equal_nan=np.issubdtype(np.asarray(b).dtype, np.floating))


def _dataitem(h5name, path, array, n):
    a = np.asarray(array)
    kind = "Float" if np.issubdtype(a.dtype, np.floating) else "Int"
    dims = f"{n}" if a.ndim == 1 else f"{n} {a.shape[1]}"
    return (f'<DataItem Dimensions="{dims}" NumberType="{kind}" Precision="{a.dtype.itemsize}" '
            f'Format="HDF">{h5name}:{path}</DataItem>')


def _comment(text):
    return text.replace("--", "- -")  # "--" may not appear in an XML comment


def _names_information(names):
    """The region names as meshio's field_data (name -> [label, dimension 3]), which meshio
    reads from the Grid's Information element; VTK's reader skips it."""
    if not names:
        return []
    keys, seen = {}, set()
    for l, n in sorted(names.items()):
        # XML has no control characters, and meshio keeps one label per name
        key = "".join(c if c.isprintable() else "?" for c in str(n))
        key = key if key not in seen else f"{key} ({int(l)})"
        seen.add(key)
        keys[l] = key
    maps = "".join(f'<map key="{escape(k, QUOTE)}" dim="3">{int(l)}</map>' for l, k in keys.items())
    return [f'<Information Name="Information" Value="{len(names)}"><![CDATA[<main>{maps}</main>]]></Information>']


def _write_xdmf(path, h5name, n_points, n_cells, point_data, cell_data, region_names=None):
    lines = ['<?xml version="1.0"?>', '<Xdmf Version="3.0"><Domain><Grid Name="taoreg" GridType="Uniform">',
             f"<!-- taoreg: {_comment(UNITS)} -->", *_names_information(region_names),
             f'<Topology TopologyType="Tetrahedron" NumberOfElements="{n_cells}">',
             _dataitem(h5name, "/mesh/tetrahedra", np.zeros((1, 4), dtype=np.int64), n_cells),
             "</Topology>", '<Geometry GeometryType="XYZ">',
             _dataitem(h5name, "/mesh/points", np.zeros((1, 3)), n_points), "</Geometry>"]
    for center, data, n, group in (("Node", point_data, n_points, "point_data"),
                                   ("Cell", cell_data, n_cells, "cell_data")):
        for name, v in data.items():
            a = np.asarray(v)
            kind = "Vector" if a.ndim == 2 and a.shape[1] == 3 else "Scalar"
            # what it holds as a comment: meshio refuses any element in an Attribute but its DataItem
            about = [f"<!-- {name}: {_comment(ABOUT[name])} -->"] if name in ABOUT else []
            lines += [*about, f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">',
                      _dataitem(h5name, f"/{group}/{name}", a, n), "</Attribute>"]
    lines.append("</Grid></Domain></Xdmf>")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")


# The 80 bytes that open a binary STL file: what its coordinates are.  SPACE=LPS is what 3D
# Slicer looks for (it reads an STL without it as LPS too); a header may not begin "solid",
# which marks an ASCII STL.
STL_HEADER = b"taoreg surface SPACE=LPS, mm (ITK physical coordinates)".ljust(80)


def write_stl(path, vertices, triangles):
    """A triangle surface as binary STL (meshio; into a staging folder), its header saying the
    coordinates are LPS mm (STL_HEADER)."""
    import meshio

    meshio.Mesh(np.asarray(vertices, dtype=np.float64), [("triangle", np.asarray(triangles))]).write(
        path, file_format="stl", binary=True)
    with open(path, "r+b") as fh:  # meshio's header names meshio only
        fh.write(STL_HEADER)


LOG = "taoreg.log"
# The line after the head of taoreg.log (the provenance), before the console
CONSOLE = "# console:\n"


def write_log(staging, console, head=""):
    """taoreg.log into a staging folder: head (lines of "# ...": the provenance), then
    console(), the run's console so far (nothing at all when both are empty)."""
    text = console() if console is not None else ""
    if head or text:
        with open(staging.path(LOG), "w", encoding="utf-8", errors="replace") as fh:
            fh.write((head + CONSOLE if head else "") + (text or ""))


def write_texts(staging, files):
    """Text files {name: text} into a staging folder (the provenance's options_used.opts)."""
    for name, text in (files or {}).items():
        with open(staging.path(name), "w", encoding="utf-8") as fh:
            fh.write(text)


@dataclass(frozen=True)
class Provenance:
    """What a run records of itself with its results: record (summary.json's `provenance`:
    the version, the command line, the options in effect and their sources, the inputs'
    SHA-256), head (the lines "# ..." that open taoreg.log), files ({name: text} written with
    the results: options_used.opts) and listed (files of the output folder written before
    the results, checkpoint.h5, whose SHA-256 summary.json's `files` lists too)."""

    record: dict
    head: str = ""
    files: dict = field(default_factory=dict)
    listed: tuple = ()

    def write_into(self, staging, summary, console=None):
        """Rank 0: the files and taoreg.log (head, then console(): the run's console) into a
        staging folder, the record into summary."""
        write_texts(staging, self.files)
        write_log(staging, console, self.head)
        summary["provenance"] = self.record

    def manifest(self, staging):
        """{name: SHA-256} of the staged files and of the listed ones the output folder holds
        as regular files with one name (a symbolic or hard link planted there is not read)."""
        found = {n: regular_sha256(os.path.join(staging.folder, n)) for n in self.listed}
        return dict(sorted({**staging.manifest(), **{n: h for n, h in found.items() if h}}.items()))


def library_provenance():
    """The Provenance of a result written by the Python API (result.write): the version; its
    taoreg.log is the result's own log lines."""
    from ..version import __version__

    record = {"taoreg_version": __version__, "written_by": "the Python API (result.write)"}
    return Provenance(record, f"# taoreg {__version__}, written by the Python API (result.write)\n")
