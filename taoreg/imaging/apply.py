"""A finished registration applied to other data, transformix's job: an intensity image or a
label map resampled onto the reference grid, moving points carried to the reference.

The map is read from a result folder (its displacement field D for images, the FE map of
result.h5 for points) or from a field file alone (transform.h5, displacement.nii.gz: images
only).  Everything goes through the functions that made the registration's own outputs, so
that applying a result to its moving labels, image and landmarks gives warped_labels,
warped_image and landmarks.csv again: fields.warp (a label map always nearest, 0 outside;
an image linear by default, fields.fill_value where the map leaves the image),
fields.transport_points (x + u(x), interpolated in the undeformed mesh),
landmarks.write_moved.  Coordinates are ITK's (LPS, mm; a CSV file's LPS or RAS, as the
caller says).  The outputs are staged and committed as one set with apply.json, the record
of what was run.  Rank 0 reads, resamples and writes; nothing here is collective.
"""
import json
import os
from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from .. import output
from ..errors import InputError
from ..output.staging import plain_name
from ..quiet import captured_stderr
from . import fields as maps
from . import io, landmarks
from .headers import image_ext
from .inputs import CSV_SYSTEMS, INTERPOLATORS
from .metrics import warp_labels as warp_labels_as_registered
from .pipeline import landmarks_input
from .result import IMAGE_FORMATS, NOTES

# The image formats written, by the output file's extension.
IMAGE_EXTENSIONS = tuple(f".{f}" for f in IMAGE_FORMATS) + (".nii",)
# How the header of taoreg's inverse field begins (result.NOTES).
INVERSE_NOTE = NOTES["inverse_displacement"].split(",")[0]
# What the output images hold, in their description (80 characters at most).
NOTE = "taoreg apply: {what} on the reference grid ({interpolator}), through D"
# How label maps are resampled, whatever an image's interpolator (labels stay labels, 0 outside).
LABELS_INTERPOLATOR = "nearest"
# The record of an apply run, written with its outputs.
RECORD = "apply.json"
# The files of a result folder that hold the displacement field D, in the order read_map prefers.
FIELD_NAMES = tuple(f"displacement.{f}" for f in IMAGE_FORMATS) + ("transform.h5",)


@dataclass
class ResultMap:
    """A registration's maps: field, the displacement field D on the reference grid
    (reference -> moving; None when none was found); fe, the FE map (mesh points, tetrahedra,
    nodal u: moving -> reference) of result.h5, None when the source is a field file."""

    source: str
    field: object = None
    fe: tuple = None

    def need_field(self, what):
        if self.field is None:
            raise InputError(f"`transform` {self.source} holds no displacement field ({', '.join(FIELD_NAMES)}) "
                             f"to resample {what} with")
        return self.field

    def need_fe(self, what):
        if self.fe is None:
            raise InputError(f"{what}: moving points are carried by the FE map x + u(x) of a result folder "
                             f"(its result.h5); `transform` {self.source} is a field file, which maps reference "
                             f"points: give the result folder")
        return self.fe


def read_map(path):
    """The ResultMap of a result folder, or of a field file (.h5 transform or image)."""
    path = os.fspath(path)
    field, result = map_files(path)
    if os.path.isdir(path):
        if field is None and result is None:
            raise InputError(f"`transform` {path} is not a result folder of taoreg's (no {', '.join(FIELD_NAMES)} "
                             f"or result.h5 in it)")
        return ResultMap(path, read_field(field) if field else None, read_fe_map(result) if result else None)
    if not os.path.isfile(path):
        raise InputError(f"`transform` {path} {'is not a file' if os.path.lexists(path) else 'does not exist'}")
    return ResultMap(path, read_field(path))


def map_files(path):
    """(the field file, result.h5) that read_map reads of a result folder (either None when
    missing), or (path, None) for a field file."""
    path = os.fspath(path)
    if not os.path.isdir(path):
        return path, None
    result = os.path.join(path, "result.h5")
    return field_file(path), result if os.path.isfile(result) else None


def field_file(folder):
    """The displacement field's file in a result folder: the one its summary.json lists among
    the registration's files (a run into the same folder in another image format leaves the
    old displacement.* there); without that list, the only displacement.* (several are
    refused), else transform.h5; None when there is none."""
    there = [n for n in FIELD_NAMES if os.path.isfile(os.path.join(folder, n))]
    files = summary_files(folder)
    listed = [n for n in there if n in files]
    if listed:
        return os.path.join(folder, listed[0])
    fields_there = [n for n in there if n.startswith("displacement.")]
    if len(fields_there) > 1:
        raise InputError(f"`transform` {folder} holds {' and '.join(fields_there)}, and no summary.json that lists "
                         f"one of them as its registration's: give the field file itself as `transform`")
    return os.path.join(folder, there[0]) if there else None


def summary_files(folder):
    """The names of the files that a result folder's summary.json lists (`files`); () when it
    has none or cannot be read."""
    try:
        with open(os.path.join(folder, "summary.json"), encoding="utf-8") as fh:
            files = json.load(fh).get("files")
    except (OSError, ValueError, AttributeError):
        return ()
    return tuple(files) if isinstance(files, dict) else ()


def read_field(path):
    """The displacement field (sitkVectorFloat64) of a transform file (.h5: an ITK
    DisplacementFieldTransform, as transform.h5) or of a vector image file.  taoreg's
    inverse field (moving -> reference: it resamples the reference onto the moving grid) is
    refused, by its name (inverse_transform.h5) or what its header says it holds."""
    inverse = InputError(f"`transform` {path} is taoreg's inverse field u (moving point x -> reference point "
                         f"x + u(x)), which does not resample moving images onto the reference: give the result "
                         f"folder, its transform.h5 or its displacement field")
    if os.path.basename(path).lower().startswith("inverse_transform"):
        raise inverse
    if path.lower().endswith((".h5", ".hdf5")):
        try:
            with captured_stderr():
                transform = sitk.ReadTransform(path)
            return sitk.DisplacementFieldTransform(transform).GetDisplacementField()
        except (RuntimeError, TypeError, ValueError) as exc:
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise InputError(f"cannot read transform {path} as a displacement field transform ({reason})") from None
    field = io.read_image(path, "displacement field image")
    notes = [field.GetMetaData(k) for k in ("descrip", "ITK_FileNotes") if field.HasMetaDataKey(k)]
    if any(n.startswith(INVERSE_NOTE) for n in notes):
        raise inverse
    if field.GetNumberOfComponentsPerPixel() != 3:
        raise InputError(f"displacement field image {path} has {field.GetNumberOfComponentsPerPixel()} components "
                         f"per voxel; a displacement field has 3")
    return field if field.GetPixelID() == sitk.sitkVectorFloat64 else sitk.Cast(field, sitk.sitkVectorFloat64)


def read_fe_map(path):
    """(points, tetrahedra, u) of a result.h5: the registered mesh and its nodal displacement."""
    import h5py

    try:
        with h5py.File(path, "r") as h5:
            points, tets = h5["mesh/points"][()], h5["mesh/tetrahedra"][()]
            u = h5["point_data/displacement"][()]
    except (OSError, KeyError) as exc:
        raise InputError(f"cannot read the FE map of {path} ({str(exc).splitlines()[0] if str(exc) else exc})") \
            from None
    return points, tets, u


def warp_image(rmap, path, interpolator=INTERPOLATORS[0], default=None, series=()):
    """(the image file at path resampled through the map, the value given where the map
    leaves it: default, or its minimum); series: as for io.image_input (a DICOM folder)."""
    image = io.image_input(path, "image", series)
    fill = maps.fill_value(image, default)
    return maps.warp(image, rmap.need_field(f"image {path}"), interpolator, fill), fill


def warp_labels(rmap, path, series=()):
    """The label map file at path resampled through the map: nearest, 0 where the map leaves
    it (as warped_labels); series: as for io.labels_input."""
    labels, _ = io.labels_input(path, "labels", series)
    return warp_labels_as_registered(labels, rmap.need_field(f"label map {path}"))


def move_points(rmap, path, system=CSV_SYSTEMS[0]):
    """(moving points, moved points, their other columns, inside the mesh) of a landmark file
    (a CSV file's coordinates in system, LPS or RAS; the points returned are LPS)."""
    points, rows, _ = landmarks_input(path, system)
    moved, outside = maps.transport_points(points, *rmap.need_fe(f"landmark file {path}"))
    return points, moved, rows, ~outside


def check_name(name, kind, option):
    """Refuse an output name that is not a plain file name, or whose extension is not a
    format of its kind ("image" or "landmarks"); option: how messages call it."""
    if not plain_name(name):
        raise InputError(f"`{option}` {name!r} must be a file name (it is written into `output`)")
    if kind == "landmarks":
        landmarks.landmark_format(name)
    elif image_ext(name) not in IMAGE_EXTENSIONS:
        raise InputError(f"`{option}` {name}: the extension chooses the format, one of {', '.join(IMAGE_EXTENSIONS)}")


def write_applied(folder, images=(), points=(), system=CSV_SYSTEMS[0], record=None):
    """Into folder, staged and committed as one set: images, (name, image, what,
    interpolator) each; points, (name, moving, moved, rows, inside) each: a .csv name gets
    the table of landmarks.csv (in system's coordinates, LPS or RAS), another the moved
    points in its format; record (a dict): written as apply.json, with `files`, the SHA-256
    of every other file written.  Returns the names written."""
    with output.Staging(folder) as st:
        for name, image, what, interpolator in images:
            io.write_image(image, st.path(name), notes=NOTE.format(what=what, interpolator=interpolator))
        for name, moving, moved, rows, inside in points:
            if landmarks.landmark_format(name) == "csv":
                landmarks.write_moved(st.path(name), moving, moved, rows, inside, system=system)
            else:
                landmarks.write_landmarks(st.path(name), np.asarray(moved), extra=rows)
        if record is not None:
            output.write_json(st.path(RECORD), {**record, "files": st.manifest()})
        written = sorted(os.listdir(st.tmp))
    return written
