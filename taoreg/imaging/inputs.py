"""The inputs of a registration of label images: what is registered, and the images and points
the results carry, as one object for register_images().

Conventions: ITK's physical coordinates, in mm, LPS (x to the patient's left, y posterior, z
superior); images are file names (any format SimpleITK reads), DICOM series folders or SimpleITK images; points
are landmark files (any of taoreg.imaging.landmarks.FORMATS) or (k, 3) arrays.  The inputs
live on rank 0: the other ranks may leave every input None (outside_mesh excepted, which
every rank uses alike).  Nothing is read when the object is made: register_images reads and
checks each input, naming it in its messages.

Nothing here imports SimpleITK: the command line's option table reads OUTSIDE_MESH and
INTERPOLATORS and CSV_SYSTEMS.
"""
from dataclasses import dataclass

from ..errors import InputError

# What the displacement fields hold beyond the mesh (imaging.fields; the first is the default).
OUTSIDE_MESH = ("extend", "identity")
# How images are resampled through a map (imaging.fields.warp): linear, nearest neighbour, cubic B-spline
# (the first is an intensity image's default; label maps are always nearest).
INTERPOLATORS = ("linear", "nearest", "bspline")
# The coordinate systems of CSV landmark files (imaging.landmarks; the first is the default).
CSV_SYSTEMS = ("LPS", "RAS")


@dataclass(frozen=True)
class RegistrationInputs:
    """The inputs of a registration of label images (register_images).

    The moving anatomy is meshed (or given as a mesh) and registered to the reference organ
    surfaces; the other inputs are carried through the map, evaluated, or add a term to the
    objective Phi.
    """

    moving_labels: object
    """The moving label image (file name or SimpleITK image): one integer label per region;
    meshed, unless moving_mesh is given (its organs are still matched in it)."""
    reference_labels: object
    """The reference label image (file name or SimpleITK image): its organ surfaces are the
    targets, unless reference_surfaces are given; its grid is the displacement field's."""
    moving_image: object = None
    """Intensities of the moving anatomy (file name or SimpleITK image; any grid): warped onto
    the reference grid (warped_image); with reference_image, an image term in Phi."""
    reference_image: object = None
    """Intensities of the reference anatomy (file name or SimpleITK image): with moving_image,
    an image term in Phi (taoreg.inverse.image); needs moving_image."""
    landmarks: object = None
    """Points of the moving anatomy (landmark file, or a (k, 3) array; LPS mm), carried by the
    map x -> x + u(x) to the reference (landmarks.csv); the registration does not see them."""
    reference_landmarks: object = None
    """The same points in the reference anatomy (landmark file or (k, 3) array, in the order of
    landmarks; needs landmarks), for evaluation only: their distances to the carried
    landmarks go to landmarks.csv and the summary."""
    landmark_pairs: tuple = None
    """(moving, reference) points, each a landmark file or a (k, 3) array (LPS mm), paired in
    order: a landmark-pair term in Phi (taoreg.inverse.pairs)."""
    moving_mesh: object = None
    """A tetrahedral mesh of the moving anatomy (TetMesh or mesh file; mm, LPS, one region id
    per tetrahedron, the labels of moving_labels) to use instead of meshing the moving labels."""
    region_key: str = None
    """The cell-data array of a moving_mesh file that holds the region ids (None: found as
    read_mesh finds it, gmsh:physical, region, ...)."""
    reference_surfaces: dict = None
    """{label: Surface or surface file} (closed, LPS mm) of each organ, to use instead of the
    surfaces made from reference_labels."""
    dicom_series: tuple = ()
    """The Series Instance UIDs that choose, in an image given as a DICOM series folder that
    holds several series, the one to read (a folder of one series needs none; a folder of
    several without one of them named is refused, listing its UIDs)."""
    outside_mesh: str = OUTSIDE_MESH[0]
    """What the displacement fields hold beyond the deformed mesh, where there is no
    simulation (imaging.fields): "extend" (the nearest simulated voxel's displacement,
    continuous) or "identity" (zero displacement)."""
    default_value: float = None
    """The value of the warped image's voxels that the map takes outside the moving image
    (None: the moving image's minimum, the background of a CT in HU as of an MR image)."""
    csv_coordinates: str = CSV_SYSTEMS[0]
    """The coordinates of CSV landmark files, those read (landmarks, reference_landmarks,
    landmark_pairs) and landmarks.csv written: "LPS" (ITK's physical coordinates, as every
    other file) or "RAS" (x and y negated, 3D Slicer's view)."""

    def __post_init__(self):
        uids = (self.dicom_series,) if isinstance(self.dicom_series, str) else self.dicom_series
        if not isinstance(uids, (tuple, list)) or not all(isinstance(u, str) and u for u in uids):
            raise InputError(f"`dicom_series` must be Series Instance UIDs (strings), not {self.dicom_series!r}",
                             collective=True)
        object.__setattr__(self, "dicom_series", tuple(uids))
        for name, value, allowed in (("outside_mesh", self.outside_mesh, OUTSIDE_MESH),
                                     ("csv_coordinates", self.csv_coordinates, CSV_SYSTEMS)):
            if value not in allowed:
                raise InputError(f"`{name}` must be one of {', '.join(allowed)}, not {value!r}", collective=True)
