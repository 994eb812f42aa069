"""The comparison's phantom cases: the folder of each (variant, seed), the case made there
with taoreg.phantom.case.make_phantom (or the one there reused), and loaded into the dict
that the methods and the metrics read: the label maps and images, the true displacement
field (sitkVectorFloat64, ITK's convention: reference -> moving, mm), the prostate's mask and
the landmarks (LPS mm) in both images.  Serial.
"""
import os

PROSTATE = 2


def load_case(folder):
    """The phantom case in folder (written by taoreg.phantom.case.make_phantom) as a dict:
    folder, reference_labels, moving_labels, reference_image, moving_image, true_field,
    prostate_mask, landmarks_moving, landmarks_reference."""
    import SimpleITK as sitk

    from ..imaging.io import read_image, read_labels
    from ..imaging.landmarks import read_landmarks

    ref_labels, _ = read_labels(os.path.join(folder, "reference_labels.nii.gz"), "reference labels")
    mov_labels, _ = read_labels(os.path.join(folder, "moving_labels.nii.gz"), "moving labels")
    case = dict(folder=folder, reference_labels=ref_labels, moving_labels=mov_labels,
                reference_image=read_image(os.path.join(folder, "reference_image.nii.gz"), "reference image"),
                moving_image=read_image(os.path.join(folder, "moving_image.nii.gz"), "moving image"),
                true_field=sitk.Cast(read_image(os.path.join(folder, "true_displacement.nii.gz"),
                                                "true displacement"), sitk.sitkVectorFloat64),
                prostate_mask=sitk.Cast(ref_labels == PROSTATE, sitk.sitkUInt8))
    case["landmarks_moving"], _ = read_landmarks(os.path.join(folder, "landmarks_moving.csv"))
    case["landmarks_reference"], _ = read_landmarks(os.path.join(folder, "landmarks_reference.csv"))
    return case


def case_folder(folder, variant, seed):
    """The folder of one case: caseSEED for the clean variant, VARIANTSEED for the others."""
    return os.path.join(folder, f"case{seed}" if variant == "clean" else f"{variant}{seed}")


def make_case(comm, folder, variant, seed, scale, spacing, truth_mesh_size, landmarks, reuse, log):
    """One phantom case made in its folder (or the one there reused), loaded."""
    from ..phantom.case import make_phantom

    case_dir = case_folder(folder, variant, seed)
    if not (reuse and os.path.exists(os.path.join(case_dir, "truth.json"))):
        make_phantom(comm, case_dir, seed=seed, scale=scale, spacing=spacing, h=truth_mesh_size,
                     n_landmarks=landmarks, variant=variant, log=log)
    return load_case(case_dir)
