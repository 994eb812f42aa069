"""A finished registration applied to other data, transformix's job: an intensity image or a
label map resampled onto the reference grid, moving points carried to the reference.

The map is read from a result folder (its displacement field D for images, the FE map of
result.h5 for points) or from a field file alone (transform.h5, displacement.nii.gz: images
only).  Everything goes through the functions that made the registration's own outputs, so
that applying a result to its moving labels, image and landmarks gives warped_labels,
warped_image and landmarks.csv again: fields.warp (nearest for labels, linear for images,
fields.fill_value where the map leaves the image), fields.transport_points (x + u(x),
interpolated in the undeformed mesh), landmarks.write_moved.  Coordinates are ITK's (LPS,
mm).  Rank 0 reads, resamples and writes; nothing here is collective.
"""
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
from .pipeline import landmarks_input
from .result import IMAGE_FORMATS, NOTES

# The image formats written, by the output file's extension.
IMAGE_EXTENSIONS = tuple(f".{f}" for f in IMAGE_FORMATS) + (".nii",)
# How the header of taoreg's inverse field begins (result.NOTES).
INVERSE_NOTE = NOTES["inverse_displacement"].split(",")[0]
# What the output images hold, in their description (80 characters at most).
NOTE = "taoreg apply: {what} on the reference grid ({interpolator}), through D"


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
            raise InputError(f"`transform` {self.source} holds no displacement field (displacement.nii.gz or "
                             f"transform.h5) to resample {what} with")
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
    if os.path.isdir(path):
        names = [f"displacement.{f}" for f in IMAGE_FORMATS] + ["transform.h5"]
        found = [os.path.join(path, n) for n in names if os.path.isfile(os.path.join(path, n))]
        result = os.path.join(path, "result.h5")
        if not found and not os.path.isfile(result):
            raise InputError(f"`transform` {path} is not a result folder of taoreg's (no displacement.nii.gz, "
                             f"transform.h5 or result.h5 in it)")
        return ResultMap(path, read_field(found[0]) if found else None,
                         read_fe_map(result) if os.path.isfile(result) else None)
    if not os.path.isfile(path):
        raise InputError(f"`transform` {path} {'is not a file' if os.path.lexists(path) else 'does not exist'}")
    return ResultMap(path, read_field(path))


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


def warp_image(rmap, path, interpolator="linear", default=None):
    """The image file at path resampled through the map (the default: its minimum)."""
    image = io.image_input(path, "image")
    return maps.warp(image, rmap.need_field(f"image {path}"), interpolator, maps.fill_value(image, default))


def warp_labels(rmap, path, interpolator="nearest", default=None):
    """The label map file at path resampled through the map (the default: 0)."""
    labels, _ = io.labels_input(path, "labels")
    return maps.warp(labels, rmap.need_field(f"label map {path}"), interpolator, 0 if default is None else default)


def move_points(rmap, path):
    """(moving points, moved points, their other columns, inside the mesh) of a landmark file."""
    points, rows, _ = landmarks_input(path)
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


def write_applied(folder, images=(), points=()):
    """Into folder, staged and committed as one set: images, (name, image, what,
    interpolator) each; points, (name, moving, moved, rows, inside) each: a .csv name gets
    the table of landmarks.csv, another the moved points in its format.  Returns the names."""
    with output.Staging(folder) as st:
        for name, image, what, interpolator in images:
            io.write_image(image, st.path(name), notes=NOTE.format(what=what, interpolator=interpolator))
        for name, moving, moved, rows, inside in points:
            if landmarks.landmark_format(name) == "csv":
                landmarks.write_moved(st.path(name), moving, moved, rows, inside)
            else:
                landmarks.write_landmarks(st.path(name), np.asarray(moved), extra=rows)
        written = sorted(os.listdir(st.tmp))
    return written
