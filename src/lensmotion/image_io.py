"""Image files for captures and results: PNG (8/16-bit) and TIFF (8/16-bit, float), with a JSON metadata sidecar.

Data stay linear: pixel values are written and read exactly as they are, with no gamma, no
rescaling and no clipping. A conversion to another file dtype happens only when asked
(``write_image(..., dtype=...)``): it rounds to the nearest integer and refuses values out of the
target's range rather than clipping them.

Metadata (capture, calibration and deblur parameters) live in a JSON sidecar next to the image,
named ``<image file>.json`` (``blurred.tif`` -> ``blurred.tif.json``). Image and sidecar are
written atomically (temporary files in the same folder, then ``os.replace``): a failed write leaves
any existing file untouched.

lensmotion works on monochrome images. Colour files are refused unless ``colour="luminance"``
is passed to :func:`read_image` (every ``lensmotion`` command does, and says so on stderr), which
forms the Rec. 709 luminance ``0.2126 R + 0.7152 G + 0.0722 B`` (alpha dropped; channels taken as
linear, like every file) and returns it in the file's own dtype, rounded for integer files: an 8-bit
RGB PNG gives uint8 luminance on the same 0..255 scale as an 8-bit greyscale PNG, so everything
downstream scales both alike.
"""

from __future__ import annotations

import contextlib
import json
import logging
from pathlib import Path

import numpy as np

from lensmotion.atomic import atomic_path
from lensmotion.paths import input_file

__all__ = ["FORMAT_DTYPES", "LUMINANCE_WEIGHTS", "check_format", "is_colour", "read_image", "write_image",
           "sidecar_path", "read_metadata"]

#: File dtypes each format stores (by lower-case extension).
FORMAT_DTYPES = {
    ".png": (np.dtype(np.uint8), np.dtype(np.uint16)),
    ".tif": (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64)),
    ".tiff": (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64)),
}
#: Rec. 709 luminance weights used by ``colour="luminance"``.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)


def _extension(path):
    suffix = Path(path).suffix.lower()
    if suffix not in FORMAT_DTYPES:
        raise ValueError(f"{path}: unknown image extension {suffix or '(none)'!r}; "
                         f"use one of {', '.join(sorted(FORMAT_DTYPES))}")
    return suffix


def sidecar_path(path):
    """Return the metadata sidecar of image ``path``: the same name with ``.json`` appended."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def read_metadata(path):
    """Read the sidecar of image ``path``; an absent sidecar gives an empty dict.

    Parameters
    ----------
    path : str or os.PathLike
        The image file (its sidecar is ``<path>.json``).

    Raises
    ------
    ValueError
        If the sidecar is not valid JSON or not a JSON object.
    """
    sidecar = sidecar_path(path)
    if not sidecar.exists():
        return {}
    try:
        metadata = json.loads(sidecar.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{sidecar}: metadata sidecar is not valid JSON ({error})") from None
    if not isinstance(metadata, dict):
        raise ValueError(f"{sidecar}: metadata sidecar must hold a JSON object, got {type(metadata).__name__}")
    return metadata


#: TIFF photometric interpretations (tifffile.PHOTOMETRIC values) that hold colour: RGB, palette, CMYK, YCbCr.
_COLOUR_PHOTOMETRICS = (2, 3, 5, 6)

_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _read_png(path):
    import imageio.v3 as iio

    with open(path, "rb") as handle:
        handle.seek(max(0, path.stat().st_size - len(_PNG_END)))
        if handle.read() != _PNG_END:
            raise EOFError("the PNG does not end with an IEND chunk")
    image = iio.imread(path)
    return image, image.ndim == 3


class _MissingCodecError(ValueError):
    """A TIFF's compression needs a codec that is not installed (the message names both)."""


@contextlib.contextmanager
def _quiet_tifffile():
    """tifffile logs its complaints about odd files on stderr; lensmotion raises one clear error instead."""
    logger = logging.getLogger("tifffile")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def _read_tiff(path):
    import tifffile

    with _quiet_tifffile(), tifffile.TiffFile(path) as tiff:
        if not tiff.pages:
            raise ValueError("no image pages")
        page = tiff.pages[0]
        photometric = page.photometric
        try:
            image = tiff.asarray()
        except ValueError as error:
            if "requires" in str(error) and "package" in str(error):
                compression = getattr(page.compression, "name", str(page.compression))
                raise _MissingCodecError(f"{path}: compressed with {compression}, which needs the imagecodecs "
                                         "package (pip install imagecodecs); it is not installed") from None
            raise
        if photometric == tifffile.PHOTOMETRIC.PALETTE and page.colormap is not None and image.ndim == 2:
            image = np.moveaxis(np.asarray(page.colormap)[:, image], 0, -1)  # indices -> 16-bit RGB
        elif photometric in _COLOUR_PHOTOMETRICS and page.planarconfig == tifffile.PLANARCONFIG.SEPARATE:
            image = np.moveaxis(image, -3, -1)  # one plane per channel -> channels last
    return image, photometric in _COLOUR_PHOTOMETRICS


def _to_monochrome(image, path, colour):
    if colour == "refuse":
        raise ValueError(f"{path}: colour image of shape {image.shape}; lensmotion expects monochrome data "
                         "(convert it, or read with colour='luminance' for Rec. 709 luminance)")
    channels = image.shape[-1]
    if channels in (1, 2):
        return image[..., 0]
    if channels not in (3, 4):
        raise ValueError(f"{path}: cannot interpret {channels} colour channels")
    luminance = np.tensordot(image[..., :3].astype(np.float64), np.asarray(LUMINANCE_WEIGHTS), axes=([-1], [0]))
    if image.dtype.kind in "ui":
        info = np.iinfo(image.dtype)
        return np.clip(np.rint(luminance), info.min, info.max).astype(image.dtype)
    return luminance.astype(image.dtype)


def is_colour(path):
    """Whether an image file holds colour (RGB, RGBA, palette, YCbCr, CMYK) rather than monochrome data.

    Reads only the file's header.

    Parameters
    ----------
    path : str or os.PathLike
        ``.png``, ``.tif`` or ``.tiff`` file.

    Returns
    -------
    bool
    """
    path = Path(path)
    if path.is_dir():
        input_file(path, "image file")
    suffix = _extension(path)
    path = input_file(path, "image file")
    try:
        if suffix == ".png":
            import imageio.v3 as iio

            return len(iio.improps(path).shape) == 3
        import tifffile

        with _quiet_tifffile(), tifffile.TiffFile(path) as tiff:
            return bool(tiff.pages) and tiff.pages[0].photometric in _COLOUR_PHOTOMETRICS
    except (OSError, ValueError, SyntaxError, KeyError, IndexError, EOFError) as error:
        raise ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not a {suffix[1:].upper()} "
                         f"({type(error).__name__}: {error})") from None


def read_image(path, *, colour="refuse", sidecar="read"):
    """Read a monochrome PNG or TIFF and its metadata sidecar.

    Parameters
    ----------
    path : str or os.PathLike
        ``.png``, ``.tif`` or ``.tiff`` file.
    colour : {'refuse', 'luminance'}, optional
        What to do with a colour file: raise (default) or convert to Rec. 709 luminance in the file's dtype
        (rounded for integer files).
    sidecar : {'read', 'ignore'}, optional
        Read ``<path>.json`` (default) or skip it and return ``{}`` (read it with :func:`read_metadata`).

    Returns
    -------
    image : (M, N) or (P, M, N) ndarray
        Pixel values exactly as stored (uint8, uint16, float32 or float64); a multi-page TIFF gives
        a stack.
    metadata : dict
        Contents of ``<path>.json``, or ``{}`` when there is none.

    Raises
    ------
    ValueError
        Unknown extension, corrupt or truncated file, colour data with ``colour='refuse'``, NaN or
        infinite values, or an unreadable sidecar.
    FileNotFoundError
        If ``path`` does not exist.
    """
    if colour not in ("refuse", "luminance"):
        raise ValueError(f"colour must be 'refuse' or 'luminance', got {colour!r}")
    if sidecar not in ("read", "ignore"):
        raise ValueError(f"sidecar must be 'read' or 'ignore', got {sidecar!r}")
    path = Path(path)
    if path.is_dir():
        input_file(path, "image file")
    suffix = _extension(path)
    path = input_file(path, "image file")
    reader = _read_png if suffix == ".png" else _read_tiff
    try:
        image, is_colour = reader(path)
    except _MissingCodecError:
        raise
    except (OSError, ValueError, SyntaxError, KeyError, IndexError, EOFError) as error:
        raise ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not a {suffix[1:].upper()} "
                         f"({type(error).__name__}: {error})") from None
    image = np.asarray(image)
    if is_colour or (suffix == ".png" and image.ndim == 3):
        image = _to_monochrome(image, path, colour)
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"{path}: expected a 2D image or a stack of them, got shape {image.shape}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"{path}: image contains NaN or infinite values")
    return image, read_metadata(path) if sidecar == "read" else {}


def check_format(path, dtype):
    """Raise ``ValueError`` unless ``path``'s format can store ``dtype`` (check before long computations).

    Parameters
    ----------
    path : str or os.PathLike
        Target image file.
    dtype : numpy dtype
        The dtype that will be written.
    """
    suffix = _extension(path)
    target = np.dtype(dtype)
    allowed = FORMAT_DTYPES[suffix]
    if target not in allowed:
        hint = " (pass dtype='uint16' or 'uint8' to round into an integer format)" if target.kind == "f" else ""
        raise ValueError(f"{path}: {suffix[1:].upper()} cannot store {target}; it stores "
                         f"{', '.join(str(d) for d in allowed)}{hint}")


def _convert(image, dtype, path):
    target = np.dtype(dtype)
    if image.dtype == target:
        return image
    if target.kind == "f":
        return image.astype(target)
    info = np.iinfo(target)
    values = np.rint(image) if image.dtype.kind == "f" else image
    low, high = values.min(), values.max()
    if low < info.min or high > info.max:
        raise ValueError(f"{path}: values span [{low}, {high}], outside {target} range [{info.min}, {info.max}]; "
                         "rescale explicitly before writing (no clipping is done)")
    return values.astype(target)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"metadata value of type {type(value).__name__} is not JSON serialisable")


def write_image(path, image, *, metadata=None, dtype=None):
    """Write a monochrome image and its metadata sidecar, both atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target ``.png``, ``.tif`` or ``.tiff`` file; its folder must exist.
    image : (M, N) or (P, M, N) ndarray
        Monochrome image (a stack only for TIFF). Values are stored as they are.
    metadata : dict, optional
        JSON-serialisable parameters (numpy scalars and arrays are converted); written to
        ``<path>.json``. Without metadata the sidecar holds ``{}``, so a stale sidecar never
        describes a new image.
    dtype : numpy dtype, optional
        File dtype. By default the image's own dtype, which the format must support (PNG: uint8,
        uint16; TIFF: also float32, float64). A conversion rounds and refuses out-of-range values.

    Raises
    ------
    ValueError
        Unknown extension, a dtype the format cannot store, colour/odd shapes, NaN or infinite
        values, out-of-range conversion, or metadata that is not JSON serialisable.
    """
    path = Path(path)
    suffix = _extension(path)
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"{path}: expected a monochrome (M, N) image or a (P, M, N) stack, got shape {image.shape}")
    if suffix == ".png" and image.ndim != 2:
        raise ValueError(f"{path}: PNG holds one monochrome plane; got shape {image.shape} (use TIFF for stacks)")
    if image.dtype.kind not in "uif":
        raise ValueError(f"{path}: unsupported image dtype {image.dtype}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"{path}: image contains NaN or infinite values")
    target = np.dtype(dtype) if dtype is not None else image.dtype
    check_format(path, target)
    data = _convert(image, target, path)
    try:
        text = json.dumps({} if metadata is None else metadata, indent=2, sort_keys=True, default=_json_default,
                          allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: metadata cannot be written as JSON ({error})") from None
    with atomic_path(path) as temporary_image, atomic_path(sidecar_path(path)) as temporary_sidecar:
        if suffix == ".png":
            import imageio.v3 as iio

            iio.imwrite(temporary_image, data, extension=".png")
        else:
            import tifffile

            tifffile.imwrite(temporary_image, data, photometric="minisblack")
        temporary_sidecar.write_text(text + "\n", encoding="utf-8")
