"""The result of a registration of label images, and the files other tools read back.

The displacement field follows ITK's resampling convention: it lives on the reference image
grid and maps each reference point y to the moving point y + D(y) (reference -> moving), so
that SimpleITK, ITK, 3D Slicer and plastimatch resample the moving image onto the reference
with it.  The nodal displacement of the mesh (result.h5) runs the other way, moving ->
reference.  Coordinates are ITK's physical ones, in mm (LPS).

Nothing here imports SimpleITK until something is written: the command line's option
table reads the defaults of ImageRegistration.write.
"""
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from .. import output
from ..errors import InputError, plain
from ..inverse.result import Registration
from ..parallel import on_root

# The formats of the result images (the first is the default), by their extension.
IMAGE_FORMATS = ("nii.gz", "nrrd", "mha")
# What each image holds, in its NIfTI header's description (80 characters at most).
NOTES = {
    "displacement": "taoreg D(y), mm, LPS: reference point y -> moving point y + D(y)",
    "inverse_displacement": "taoreg u(x), mm, LPS: moving point x -> reference point x + u(x)",
    "field_mask": "taoreg: 1 where the FE simulation reaches, 0 beyond (extended or zero)",
    "jacobian": "taoreg det(I + grad D) of displacement.{format} (1: volume kept, <= 0: folded)",
    "warped_labels": "taoreg: moving labels on the reference grid (nearest), through D",
    "warped_image": "taoreg: moving image on the reference grid (linear), through D",
}
# summary.json's map.outside_mesh: what the fields hold beyond the mesh (the images' format
# filled in when written).
OUTSIDE_SAYS = {
    "extend": "extended: a voxel outside the deformed mesh takes the displacement of the nearest voxel inside "
              "(field_mask.{format}: 1 where the simulation reaches)",
    "identity": "identity (zero displacement) for voxels outside the deformed mesh (field_mask.{format}: 1 where the "
                "simulation reaches)"}


def surface_stem(label, names):
    """surface_2_prostate (surface_2 without a name; the name kept to letters, digits, - and _)."""
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in str((names or {}).get(int(label), "")))
    return f"surface_{int(label)}" + (f"_{name}" if name else "")


@dataclass
class ImageRegistration(Registration):
    """A finished registration of label images: the Registration of the mesh made from the
    moving labels, and its images and points on rank 0 (None on the other ranks).

    field: the ITK displacement field on the reference grid (sitkVectorFloat64, reference ->
    moving); inverse_field: the FE map on the moving grid (moving -> reference); field_mask,
    inverse_field_mask: 1 where the simulation reaches (the fields are filled beyond);
    warped_labels, warped_image: the moving labels (nearest) and image (linear, None without
    a moving image) resampled through it; landmarks: the moving landmarks carried by the FE
    map, x + u(x) ((k, 3), None without landmarks), landmarks_moving: the input points,
    landmark_rows: their other columns, landmark_format: the input file's format (see
    imaging.landmarks.FORMATS), landmarks_inside: (k,) False for points outside the mesh,
    landmarks_reference: the same points in the reference (evaluation only) or None;
    csv_coordinates: those of landmarks.csv, LPS (as every other file) or RAS; outside_mesh:
    what the fields hold beyond the mesh (summary.json's map.outside_mesh says it);
    moving_labels, reference_labels, moving_image: the inputs; moving_on_reference: the
    moving labels on the reference grid (the "before" of the metrics); organs: the matched
    labels; label_names: {label: name} for the report.  summary adds, per
    organ, Dice and surface distances before and after, the map's smallest det(I + grad u)
    and its inverted elements, and the mesh quality.
    """

    field: object = None
    field_mask: object = None
    inverse_field: object = None
    inverse_field_mask: object = None
    warped_labels: object = None
    warped_image: object = None
    landmarks: object = None
    landmarks_moving: object = None
    landmark_rows: list = None
    landmark_format: str = "csv"
    landmarks_inside: object = None
    landmarks_reference: object = None
    moving_labels: object = None
    reference_labels: object = None
    moving_image: object = None
    moving_on_reference: object = None
    reference_surfaces: dict = None
    organs: tuple = ()
    csv_coordinates: str = "LPS"
    outside_mesh: str = "extend"

    def write(self, folder, report=True, render=plain, console=None, vtu=False, image_format=IMAGE_FORMATS[0],
              provenance=None):
        """Write every result into folder (created if missing), all under temporary names and
        renamed together at the end; returns the names written.  report: also report.png;
        console, provenance: as for Registration.write (taoreg.log); vtu: also result.vtu;
        image_format: the images' (one of IMAGE_FORMATS: displacement.nii.gz, .nrrd or .mha, ...).

        Collective: rank 0 writes; an error there is raised on every rank."""
        if image_format not in IMAGE_FORMATS:
            raise InputError(f"`image_format` must be one of {', '.join(IMAGE_FORMATS)}, not {image_format!r}",
                             collective=True)
        return on_root(self.comm, self._write_images, folder, report, render, console, vtu, image_format,
                       provenance)

    def _write_images(self, folder, report, render, console, vtu, image_format, provenance):
        import SimpleITK as sitk

        from .io import write_image, write_transform
        from .metrics import jacobian_determinant
        from .transformix import NAME, write_parameters
        from . import landmarks

        t = time.perf_counter()
        mesh = self.mesh

        def image(img, stem, notes=None):
            write_image(img, st.path(f"{stem}.{image_format}"), notes=(notes or NOTES[stem]).format(format=image_format))

        if isinstance(self.summary.get("map"), dict) and self.outside_mesh in OUTSIDE_SAYS:
            self.summary["map"]["outside_mesh"] = OUTSIDE_SAYS[self.outside_mesh].format(format=image_format)

        with output.Staging(folder) as st:
            self.write_into(st, render)
            image(self.field, "displacement")
            write_transform(self.field, st.path("transform.h5"))
            write_parameters(st.path(NAME), self.field, f"displacement.{image_format}")
            image(self.field_mask, "field_mask")
            image(self.inverse_field, "inverse_displacement")
            write_transform(self.inverse_field, st.path("inverse_transform.h5"))
            image(self.inverse_field_mask, "inverse_field_mask", NOTES["field_mask"])
            image(sitk.Cast(jacobian_determinant(self.field), sitk.sitkFloat32), "jacobian")
            image(self.warped_labels, "warped_labels")
            output.write_result(st.path("moving_mesh.h5"), st.path("moving_mesh.xdmf"), mesh.points, mesh.tets,
                                cell_data={"region": mesh.regions}, region_names=self.label_names)
            self._write_surfaces(st)
            if vtu:
                self.write_vtu(st.path("result.vtu"))
            if self.warped_image is not None:
                image(self.warped_image, "warped_image")
            if self.landmarks is not None:
                self._write_landmarks(st, landmarks)
            if report:
                self._report_or_say_why(st.path("report.png"))
            self.write_summary(st, render, t, console, provenance)
            written = sorted(os.listdir(st.tmp))
        return written

    def _write_surfaces(self, st):
        """Per organ, its surface in STL (LPS mm, which 3D Slicer assumes for STL): the moving
        mesh's (moving), the same moved by u (registered) and the target (reference)."""
        from ..inverse.surfaces import organ_faces

        for organ in self.organs:
            used, triangles = np.unique(organ_faces(self.mesh, organ), return_inverse=True)
            triangles = triangles.reshape(-1, 3)
            stages = [("moving", self.mesh.points[used], triangles),
                      ("registered", self.mesh.points[used] + self.displacement[used], triangles)]
            ref = (self.reference_surfaces or {}).get(organ)
            if ref is not None:
                stages.append(("reference", ref.vertices, ref.triangles))
            stem = surface_stem(organ, self.label_names)
            for stage, vertices, tris in stages:
                output.write_stl(st.path(f"{stem}_{stage}.stl"), vertices, tris)

    def _write_landmarks(self, st, landmarks):
        """landmarks.csv (id, the input's columns, moved and moving points, displacement,
        inside_mesh) and, for a Slicer or elastix input, the moved points in its format."""
        k = len(self.landmarks)
        rows = self.landmark_rows or [{} for _ in range(k)]
        inside = self.landmarks_inside if self.landmarks_inside is not None else [True] * k
        moving = self.landmarks_moving if self.landmarks_moving is not None else self.landmarks
        landmarks.write_moved(st.path("landmarks.csv"), moving, self.landmarks, rows, inside,
                              reference=self.landmarks_reference, system=self.csv_coordinates)
        if self.landmark_format != "csv":
            ext = landmarks.FORMATS[self.landmark_format][2]
            landmarks.write_landmarks(st.path("landmarks" + ext), self.landmarks, extra=rows)

    def _report_or_say_why(self, path):
        """report.png, or, when drawing it fails (matplotlib refuses a label name such as
        "$x$" as mathtext, a font is missing, ...), a WARNING line and the reason in
        summary.json: a picture is never worth the results of a finished registration."""
        try:
            self._write_report(path)
            self.summary["report"] = "report.png"
        except Exception as exc:  # noqa: BLE001 - whatever the plotting stack raises
            if os.path.exists(path):
                os.remove(path)
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            self.summary["report"] = f"not written: {why}"
            print(f"taoreg: WARNING: report.png not written ({why}); every other result is", file=sys.stderr,
                  flush=True)

    def _write_report(self, path):
        from .report import write_qa_report

        write_qa_report(path, self)
