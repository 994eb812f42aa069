"""What image files' headers (and a NIfTI file's voxels) say, read by taoreg itself before
ITK reads the image, for what ITK's readers change without a word.

ITK's NIfTI reader makes a pixdim of 0 or NaN 1 mm, fills the voxels missing from a file cut
short with zeros and turns NaN and +-inf voxels into 0; its NIfTI, MetaImage and NRRD readers
read a negative spacing as positive with the axis flipped, and NRRD's `spacings` NaN as 1 mm.
So the few fields that matter are read here from the file: each function returns a one-line
reason (or the offending voxel), or None when the file is fine or not of its format (ITK's
verdict then stands).  Voxel indices are (x, y, z), ITK's order.  Nothing here imports
SimpleITK.
"""
import os

import numpy as np

# Voxels handled at once when scanning voxels (here, and in imaging.io for labels).
CHUNK = 1 << 20


UNREAD = object()  # a header not read yet (None: read, not NIfTI)


def nifti_header(path):
    """The fields of a NIfTI-1 or NIfTI-2 header that taoreg checks itself: a dict with
    version (1 or 2), order (struct byte order), size (header bytes), dims (dim[0..7]),
    pixdim (pixdim[0..7]), datatype, bitpix and offset (vox_offset); None when the file
    is not NIfTI (.nii, .nii.gz, or the .hdr of a .hdr/.img pair) or cannot be read here
    (ITK's verdict then stands)."""
    import gzip
    import struct
    import zlib

    name = path.lower()
    if not name.endswith((".nii", ".nii.gz", ".hdr", ".hdr.gz")):
        return None
    try:
        with (gzip.open(path, "rb") if name.endswith(".gz") else open(path, "rb")) as fh:
            head = fh.read(540)
    except (OSError, EOFError, zlib.error):
        return None  # SimpleITK reads it or says why
    for order in "<>":
        if len(head) >= 348 and struct.unpack(order + "i", head[:4])[0] == 348:
            return dict(version=1, order=order, size=348, dims=struct.unpack(order + "8h", head[40:56]),
                        datatype=struct.unpack(order + "h", head[70:72])[0],
                        bitpix=struct.unpack(order + "h", head[72:74])[0],
                        pixdim=struct.unpack(order + "8f", head[76:108]),
                        offset=int(struct.unpack(order + "f", head[108:112])[0]))
        if len(head) >= 540 and struct.unpack(order + "i", head[:4])[0] == 540:
            return dict(version=2, order=order, size=540, dims=struct.unpack(order + "8q", head[16:80]),
                        datatype=struct.unpack(order + "h", head[12:14])[0],
                        bitpix=struct.unpack(order + "h", head[14:16])[0],
                        pixdim=struct.unpack(order + "8d", head[104:168]),
                        offset=struct.unpack(order + "q", head[168:176])[0])
    return None


def nifti_shortfall(path, h=UNREAD):
    """Why a NIfTI file's voxel data is cut short (a one-line reason), or None.

    ITK's NIfTI reader fills missing voxels with zeros without a word, so a truncated
    download would pass for an image."""
    import gzip
    import struct
    import zlib

    gz = path.lower().endswith(".nii.gz")
    if not (gz or path.lower().endswith(".nii")):
        return None
    h = nifti_header(path) if h is UNREAD else h
    if h is None:
        return None
    dims, bitpix, offset = h["dims"], h["bitpix"], h["offset"]
    if not 1 <= dims[0] <= 7:
        return None
    expected = max(offset, 352) + int(np.prod([max(d, 1) for d in dims[1:dims[0] + 1]])) * bitpix // 8
    if not gz:
        found = os.path.getsize(path)
        return f"the file is truncated ({found} of {expected} bytes)" if found < expected else None
    # The gzip trailer holds the data size mod 2^32; only when it disagrees (a cut file, or
    # several gzip members) is the whole stream decompressed to count.
    with open(path, "rb") as fh:
        fh.seek(-4, os.SEEK_END)
        if struct.unpack("<I", fh.read(4))[0] == expected % 2**32:
            return None
    found = 0
    try:
        with gzip.open(path, "rb") as fh:
            while True:
                block = fh.read(1 << 22)
                if not block:
                    break
                found += len(block)
    except (OSError, EOFError, zlib.error):
        return f"the compressed data is cut short or corrupt (expected {expected} bytes)"
    return f"the file is truncated ({found} of {expected} bytes)" if found < expected else None


def header_spacing(path, h=UNREAD):
    """Why the voxel spacing an image file's header gives is unusable (a one-line reason),
    or None; read from the header itself, before ITK reads the image.  ITK's NIfTI reader
    reads a pixdim of 0 or NaN as 1 mm, and NIfTI's, MetaImage's and NRRD's readers a
    negative spacing as positive with the axis flipped; NRRD's reads `spacings` NaN as 1 mm:
    an image on a made-up grid.  Only the spatial axes count (NRRD's vector axis of a
    vector image has spacing NaN)."""
    values, field = None, None
    h = nifti_header(path) if h is UNREAD else h
    if h is not None:
        if 1 <= h["dims"][0] <= 7:
            n = min(h["dims"][0], 3)
            values, field = list(h["pixdim"][1:n + 1]), f"pixdim[1..{n}]"
    elif image_ext(path) in (".mha", ".mhd"):
        fields = _text_header(path, "=", "elementdatafile")
        values, field = _numbers(fields.get("elementspacing", "").split()[:3]), "ElementSpacing"
    elif image_ext(path) in (".nrrd", ".nhdr"):
        fields = _text_header(path, ":", None)
        spacings = fields.get("spacings", "").split()
        kinds = fields.get("kinds", "").split()
        if len(kinds) == len(spacings):  # the axes of a vector's components have no spacing
            spacings = [v for v, k in zip(spacings, kinds) if k.lower() in ("domain", "space", "time", "???", "none")]
        values, field = _numbers(spacings[:3]), "spacings"
    if not values or all(np.isfinite(v) and v > 0 for v in values):
        return None
    shown = " ".join(f"{v:g}" for v in values)
    return f"the voxel spacing in its header ({field} {shown}) must be finite and positive"


def _text_header(path, separator, last):
    """{field (lower case): value} of a text header (MetaImage "Key = value", NRRD "key:
    value"), which ends at the field `last` (MetaImage's ElementDataFile) or else at the
    first empty line (NRRD); {} when it cannot be read (ITK's verdict then stands)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read(1 << 16).decode("latin-1")
    except OSError:
        return {}
    fields = {}
    for line in text.splitlines():
        key, sep, value = line.partition(separator)
        key = key.strip().lower()
        if (last is None and not line.strip()) or key == last:
            break
        if sep and key not in fields:
            fields[key] = value.strip()
    return fields


def _numbers(tokens):
    """The tokens as floats, or None when one is not a number (ITK's verdict then stands)."""
    try:
        return [float(t) for t in tokens]
    except ValueError:
        return None


def nifti_nonfinite_voxel(path, h=UNREAD):
    """(x, y, z, value) of the first NaN or infinite voxel of a floating-point NIfTI file
    (NIfTI-1 or -2: .nii, .nii.gz, or a .hdr with its .img), or None.  ITK's NIfTI reader
    turns NaN and +-inf into 0 (so a NaN label would pass for background, an inf intensity
    for air): the voxels are read here from the file itself, a block at a time."""
    import gzip

    h = nifti_header(path) if h is UNREAD else h
    # float32, float64, complex64, complex128: (component type, components per voxel)
    kinds = {16: ("f4", 1), 64: ("f8", 1), 32: ("f4", 2), 1792: ("f8", 2)}
    if h is None or h["datatype"] not in kinds or not 1 <= h["dims"][0] <= 7:
        return None
    kind, per_voxel = kinds[h["datatype"]]
    dtype = np.dtype(h["order"] + kind)
    name = path.lower()
    if name.endswith((".nii", ".nii.gz")):
        data, start = path, max(h["offset"], h["size"] + 4)
    else:  # a pair: the voxels are in the .img beside the .hdr
        stem = path[:-7] if name.endswith(".hdr.gz") else path[:-4]
        data = next((stem + e for e in (".img", ".img.gz", ".IMG", ".IMG.GZ") if os.path.isfile(stem + e)), None)
        if data is None:
            return None
        start = max(h["offset"], 0)
    dims = [max(int(d), 1) for d in h["dims"][1:4]]
    # the voxels' values, and no byte beyond them (a file may have trailing bytes, an extension)
    count = int(np.prod([max(int(d), 1) for d in h["dims"][1:h["dims"][0] + 1]], dtype=np.float64)) * per_voxel
    try:
        with (gzip.open(data, "rb") if data.lower().endswith(".gz") else open(data, "rb")) as fh:
            fh.seek(start)
            seen = 0
            while seen < count:
                block = fh.read(dtype.itemsize * min(CHUNK, count - seen))
                if not block:
                    return None
                values = np.frombuffer(block[:len(block) - len(block) % dtype.itemsize], dtype=dtype)
                finite = np.isfinite(values)
                if not finite.all():
                    k = int(np.argmin(finite))
                    i = (seen + k) // per_voxel
                    return i % dims[0], (i // dims[0]) % dims[1], (i // (dims[0] * dims[1])) % dims[2], \
                        float(values[k])
                seen += len(values)
            return None
    except (OSError, EOFError, ValueError):
        return None  # a corrupt file: ITK's reader, or the size check, says why


def image_ext(path):
    """The extension of a file name, in lower case, with a .gz kept: ".nii.gz", ".mha"."""
    name = os.path.basename(path).lower()
    if name.endswith(".gz") and "." in name[:-3]:
        return os.path.splitext(name[:-3])[1] + ".gz"
    return os.path.splitext(name)[1]
