"""The elastix parameter file of a result set (TransformParameters.txt), for transformix users.

transformix applies a DeformationFieldTransform as ITK's DisplacementFieldTransform does:
the field lives on the fixed (reference) grid and takes each fixed point y to the moving
point y + D(y), interpolated linearly between voxels (DeformationFieldInterpolationOrder 1).
That is taoreg's displacement field, so the file only names it and the reference grid
(Size, Spacing, Origin, Direction: elastix writes the direction matrix column by column) on
which transformix resamples the moving image.  The field's name is relative: transformix
finds it when run from the result folder (or give the path in the file).  The resampler is
set for label maps (nearest neighbour, default 0); for an intensity image a comment in the
file says what to change.
"""
import numpy as np

NAME = "TransformParameters.txt"


def _numbers(values):
    return " ".join(repr(float(v)) if isinstance(v, float) else str(int(v)) for v in values)


def parameter_text(field, field_name):
    """The text of TransformParameters.txt for the displacement field image `field` (a
    SimpleITK image on the reference grid) written as `field_name` beside it."""
    direction = np.array(field.GetDirection(), dtype=np.float64).reshape(3, 3)
    ext = field_name.split(".", 1)[1] if "." in field_name else "nii.gz"
    lines = [
        "// taoreg: the registration's displacement field D for transformix (elastix's parameter file).",
        "// D maps each reference (fixed) point y to the moving point y + D(y), mm, LPS: transformix -tp this",
        "// file -in moving.nii.gz resamples a moving image onto the reference grid, as warped_labels is.",
        '(Transform "DeformationFieldTransform")',
        f'(DeformationFieldFileName "{field_name}")',
        "(DeformationFieldInterpolationOrder 1)",
        "(NumberOfParameters 0)",
        '(InitialTransformParametersFileName "NoInitialTransform")',
        '(HowToCombineTransforms "Compose")',
        "(FixedImageDimension 3)",
        "(MovingImageDimension 3)",
        '(FixedInternalImagePixelType "float")',
        '(MovingInternalImagePixelType "float")',
        f"(Size {_numbers(field.GetSize())})",
        "(Index 0 0 0)",
        f"(Spacing {_numbers(float(s) for s in field.GetSpacing())})",
        f"(Origin {_numbers(float(o) for o in field.GetOrigin())})",
        f"(Direction {_numbers(float(d) for d in direction.T.ravel())})",
        '(UseDirectionCosines "true")',
        '(Resampler "DefaultResampler")',
        "// for a label map, as warped_labels; for an intensity image, as warped_image:",
        '// (ResampleInterpolator "FinalLinearInterpolator") and the image\'s background as DefaultPixelValue',
        '(ResampleInterpolator "FinalNearestNeighborInterpolator")',
        "(DefaultPixelValue 0)",
        f'(ResultImageFormat "{ext}")',
        '(ResultImagePixelType "int")',
        '(CompressResultImage "true")',
    ]
    return "\n".join(lines) + "\n"


def write_parameters(path, field, field_name):
    """TransformParameters.txt at path (into a staging folder) for the field written as
    field_name beside it."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(parameter_text(field, field_name))
