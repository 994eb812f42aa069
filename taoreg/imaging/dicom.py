"""DICOM series folders, read with SimpleITK's ImageSeriesReader (GDCM), the series chosen by
its Series Instance UID when the folder holds several.

A folder given as an image is a DICOM series folder or an error that says it is not one:
SimpleITK's GDCM lists the series of the files directly in it (not in sub-folders), sorts
each series' slices along their normal, and reads them as one volume.
"""
import SimpleITK as sitk

from ..errors import InputError
from ..quiet import captured_stderr


def series_ids(folder):
    """The Series Instance UIDs of the DICOM files in a folder (GDCM's order; () for none)."""
    with captured_stderr():  # GDCM warns on the console of a folder with no series
        return tuple(sitk.ImageSeriesReader.GetGDCMSeriesIDs(folder))


def series_files(folder, where, series=()):
    """The files of the one DICOM series of a folder, or of the one whose UID `series` names
    when it holds several; an InputError naming the folder (`where`) otherwise."""
    ids = series_ids(folder)
    if not ids:
        raise InputError(f"{where} is a folder but not a DICOM series (SimpleITK's GDCM finds no DICOM series "
                         f"in it): give an image file, or the folder of one DICOM series")
    chosen = [uid for uid in ids if uid in series] if len(ids) > 1 else list(ids)
    if len(chosen) != 1:
        named = "names none of them" if not chosen else f"names {len(chosen)} of them"
        raise InputError(f"{where} holds {len(ids)} DICOM series and `dicom_series` {named}: choose one by its "
                         f"UID ({', '.join(ids)})")
    with captured_stderr():
        return tuple(sitk.ImageSeriesReader.GetGDCMSeriesFileNames(folder, chosen[0]))


def read_series(files):
    """The volume of a DICOM series' files (as series_files gives them)."""
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(list(files))
    return reader.Execute()
