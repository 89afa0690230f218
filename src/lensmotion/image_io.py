"""Image files for captures and results: PNG (8/16-bit) and TIFF (8/16-bit, float), camera raw files (read only),
with a JSON metadata sidecar.

Data stay linear: pixel values are written and read exactly as they are, with no gamma, no rescaling and no
clipping. A conversion to another file dtype happens only when asked (``write_image(..., dtype=...)``): it rounds
to the nearest integer and refuses values out of the target's range rather than clipping them.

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

Camera files. Compressed TIFFs (LZW, Deflate, JPEG, PackBits, ...) are decoded by tifffile through
imagecodecs. Samples of 9-15 bits (packed, ``BitsPerSample=12``) are read as uint16 holding the stored values
(0..4095 for 12 bits); 12-bit data in 16-bit samples are read as stored too (0..4095, or 0..65520 when the
camera shifted them up by 4 bits). Nothing is rescaled: :func:`image_info` tells the white level (from
``BitsPerSample``, ``MaxSampleValue``/``SMaxSampleValue`` or the container) and a file holding values above
the maximum it declares is refused. Camera raw files (:data:`RAW_EXTENSIONS`) are read through rawpy (LibRaw):
the sensor values of the visible area (LibRaw's ``raw_image_visible``), uint16, linear, not demosaiced, black
level not subtracted (:func:`image_info` gives black and white levels). A monochrome sensor's raw is the image;
a colour (Bayer) mosaic is refused unless ``raw="mosaic"`` (the undemosaiced mosaic) or ``raw="green"`` (the
two green sites of each 2x2 cell averaged, half resolution) is passed. A file whose content does not match its
extension (a PNG named ``.tif``, text named ``.dng``) is refused by name.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import operator
import os
import struct
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from lensmotion.atomic import atomic_paths
from lensmotion.paths import input_file

__all__ = ["FORMAT_DTYPES", "RAW_EXTENSIONS", "LUMINANCE_WEIGHTS", "MAX_PIXELS", "ImageInfo", "check_format",
           "image_info", "is_colour", "read_image", "read_image_shape", "write_image", "sidecar_path", "read_metadata"]

#: File dtypes each format stores (by lower-case extension); the formats :func:`write_image` writes.
FORMAT_DTYPES = {
    ".png": (np.dtype(np.uint8), np.dtype(np.uint16)),
    ".tif": (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64)),
    ".tiff": (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64)),
}
#: Camera raw extensions :func:`read_image` reads through rawpy (LibRaw); read only. Adobe DNG, Hasselblad
#: 3FR/FFF, Sony ARW/SRF/SR2, Canon CR2/CR3/CRW, Kodak DCR/KDC, Epson ERF, Phase One IIQ, Mamiya MEF, Leaf MOS,
#: Minolta MRW, Nikon NEF/NRW, Olympus ORF, Pentax PEF, Fujifilm RAF, Panasonic RW2, Leica RWL, Samsung SRW.
RAW_EXTENSIONS = (".dng", ".3fr", ".arw", ".cr2", ".cr3", ".crw", ".dcr", ".erf", ".fff", ".iiq", ".kdc", ".mef",
                  ".mos", ".mrw", ".nef", ".nrw", ".orf", ".pef", ".raf", ".rw2", ".rwl", ".sr2", ".srf", ".srw")
#: Rec. 709 luminance weights used by ``colour="luminance"``.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
#: Most pixels :func:`read_image` reads from one file by default (every page of a stack counted), checked from the
#: file's header before anything is decoded: 2**27, eight full 4872x3248 frames of the KAI-16000 and more, or a
#: 11585x11585 image (256 MiB as uint16). A corrupt header asking for hundreds of GiB, or a small compressed file
#: that decodes to billions of pixels (a decompression bomb), is refused with a message instead of exhausting
#: memory. Pass ``max_pixels=`` to :func:`read_image` to read larger files.
MAX_PIXELS = 2 ** 27

_RAW_OPTIONS = ("refuse", "mosaic", "green")


@dataclasses.dataclass(frozen=True)
class ImageInfo:
    """What the array :func:`read_image` returns holds: its scale, levels and colour layout.

    Attributes
    ----------
    format : {'png', 'tiff', 'raw'}
        How the file was read (raw: through rawpy/LibRaw).
    shape : tuple of int
        Shape of the array read (with the same ``colour`` and ``raw`` options).
    dtype : numpy dtype
        Its dtype.
    kind : {'monochrome', 'luminance', 'mosaic', 'green'}
        Monochrome data; the Rec. 709 luminance of a colour file; a colour raw's undemosaiced mosaic (each pixel
        one colour, see ``cfa_pattern``); or the mean of the two green sites of each 2x2 cell of a Bayer mosaic.
    white_level : int or None
        The largest value the data can hold, the saturation (white) level: from ``BitsPerSample``,
        ``MaxSampleValue``/``SMaxSampleValue`` or the sample size for TIFF, the bit depth for PNG, LibRaw's white
        level for raw files (DNG ``WhiteLevel``). None for floating-point data.
    white_level_from : str
        Where ``white_level`` comes from, in words.
    black_level : float or None
        The value of no light, not subtracted from the data: from the raw file (DNG ``BlackLevel``); None for
        PNG/TIFF (they record none) and for a mosaic whose sites differ (see ``cfa_black_levels``).
    cfa_pattern : str or None
        For ``kind='mosaic'``: the colours of the filter's repeating cell from the array's top-left pixel, row by
        row (``'RGGB'`` for a 2x2 Bayer cell; rows of larger cells joined by ``'/'``).
    cfa_black_levels : tuple of tuple of float, or None
        For ``kind='mosaic'``: the black level of each site of that cell (``[row][column]``).

    ``significant_bits`` is the bit length of ``white_level`` (12 for 4095).
    """

    format: str
    shape: tuple
    dtype: np.dtype
    kind: str
    white_level: int | None
    white_level_from: str
    black_level: float | None = None
    cfa_pattern: str | None = None
    cfa_black_levels: tuple | None = None

    @property
    def significant_bits(self):
        """Bits needed for ``white_level`` (None for floating-point data)."""
        return None if self.white_level is None else int(self.white_level).bit_length()


def _extension(path, *, reading=False):
    suffix = Path(path).suffix.lower()
    if suffix in FORMAT_DTYPES:
        return suffix
    if suffix in RAW_EXTENSIONS:
        if reading:
            return suffix
        raise ValueError(f"{path}: lensmotion reads camera raw files ({suffix}) but does not write them; "
                         f"use one of {', '.join(sorted(FORMAT_DTYPES))}")
    known = ", ".join(sorted(FORMAT_DTYPES))
    if reading:
        known += " or a camera raw file (" + ", ".join(RAW_EXTENSIONS) + ")"
    raise ValueError(f"{path}: unknown image extension {suffix or '(none)'!r}; use one of {known}")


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
    except RecursionError:
        raise ValueError(f"{sidecar}: metadata sidecar is not valid JSON (nested too deeply)") from None
    except ValueError:  # an integer literal beyond Python's int string-conversion limit
        raise ValueError(f"{sidecar}: metadata sidecar is not valid JSON (it holds a number too large to read, an "
                         f"integer of more than {sys.get_int_max_str_digits()} digits)") from None
    if not isinstance(metadata, dict):
        raise ValueError(f"{sidecar}: metadata sidecar must hold a JSON object, got {type(metadata).__name__}")
    return metadata


#: TIFF photometric interpretations (tifffile.PHOTOMETRIC values) that hold colour: RGB, palette, CMYK, YCbCr.
_COLOUR_PHOTOMETRICS = (2, 3, 5, 6)
_PHOTOMETRIC_CFA = 32803
_TAG_DNG_VERSION = 50706

_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"

#: What a file holds, by its first bytes: (offset, magic bytes, format key of _FORMAT_NAMES).
_SIGNATURES = (
    (0, b"\x89PNG\r\n\x1a\n", "png"),
    (0, b"II*\x00", "tiff"), (0, b"MM\x00*", "tiff"), (0, b"II+\x00", "tiff"), (0, b"MM\x00+", "tiff"),
    (0, b"\xff\xd8\xff", "jpeg"), (0, b"GIF8", "gif"), (0, b"BM", "bmp"), (8, b"WEBP", "webp"),
    (0, b"\x00\x00\x00\x0cjP  ", "jpeg2000"), (0, b"%PDF", "pdf"), (0, b"PK\x03\x04", "zip"),
    (0, b"FUJIFILMCCD-RAW", "raf"), (0, b"IIRO", "orf"), (0, b"IIRS", "orf"), (0, b"MMOR", "orf"),
    (0, b"IIU\x00", "rw2"), (4, b"ftypcrx ", "cr3"), (6, b"HEAPCCDR", "crw"), (0, b"\x00MRM", "mrw"),
)
_FORMAT_NAMES = {"png": "a PNG", "tiff": "a TIFF", "jpeg": "a JPEG", "gif": "a GIF", "bmp": "a BMP",
                 "webp": "a WebP", "jpeg2000": "a JPEG 2000", "pdf": "a PDF", "zip": "a ZIP archive",
                 "raf": "a Fujifilm RAF raw", "orf": "an Olympus ORF raw", "rw2": "a Panasonic RW2 raw",
                 "cr3": "a Canon CR3 raw", "crw": "a Canon CRW raw", "cr2": "a Canon CR2 raw",
                 "mrw": "a Minolta MRW raw", "text": "a text", "empty": "an empty"}
_RENAME_TO = {"png": ".png", "tiff": ".tif", "cr2": ".cr2", "raf": ".raf", "orf": ".orf", "rw2": ".rw2",
              "cr3": ".cr3", "crw": ".crw", "mrw": ".mrw"}


def _sniff(path):
    """The format ``path``'s first bytes announce (a key of ``_FORMAT_NAMES``), or None when unrecognised."""
    with open(path, "rb") as handle:
        head = handle.read(1024)
    if not head:
        return "empty"
    for offset, magic, name in _SIGNATURES:
        if head[offset:offset + len(magic)] == magic:
            if name == "tiff" and head[8:10] == b"CR":
                return "cr2"
            return name
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as error:  # a multi-byte character cut at 1024 bytes is still text
        text = head[:error.start].decode("utf-8") if error.start > len(head) - 4 else None
    if text and all(char.isprintable() or char in "\t\n\r\f\v" for char in text):
        return "text"
    return None


def _check_content(path, suffix):
    """Refuse a file whose first bytes say it is not what its extension says (clear names, no deep traceback)."""
    found = _sniff(path)
    if suffix in RAW_EXTENSIONS:
        expected = ("tiff",) if suffix == ".dng" else ("tiff", "cr2", "raf", "orf", "rw2", "cr3", "crw", "mrw", None)
        what = f"a {suffix[1:].upper()} camera raw file"
    else:
        expected = ("png",) if suffix == ".png" else ("tiff",)
        what = f"a {'PNG' if suffix == '.png' else 'TIFF'}"
    if found in expected:
        return
    if found == "empty" or found is None:
        why = "the file is empty" if found == "empty" else "its first bytes are no known image format"
        raise ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not {what} ({why})")
    description, rename = _FORMAT_NAMES[found] + " file", _RENAME_TO.get(found)
    advice = f"rename it to {rename}" if rename else "lensmotion reads PNG, TIFF and camera raw files"
    if found == "jpeg":
        advice += "; JPEG is lossy and gamma-encoded, so convert the camera's original data instead"
    raise ValueError(f"{path}: cannot read image; it is {description}, not {what} as its {suffix} extension says; "
                     f"{advice}")


def _check_pixels(path, shape, samples, max_pixels):
    """Refuse an image of ``shape`` (from the file's header) holding more than ``max_pixels`` pixels."""
    count = math.prod(int(size) for size in shape) // max(1, int(samples))
    if count > max_pixels:
        raise _Refused(f"{path}: the image is {'x'.join(str(int(size)) for size in shape)} ({count:,} pixels), more "
                       f"than the {max_pixels:,} pixels lensmotion reads from a file; refused unread: a corrupt "
                       "header, or a file that decodes to far more data than it holds (pass max_pixels= to "
                       "read_image for a larger image)")


def _check_max_pixels(max_pixels):
    try:
        limit = operator.index(max_pixels)
    except TypeError:
        limit = 0
    if isinstance(max_pixels, bool) or limit < 1:
        raise ValueError(f"max_pixels must be a positive integer, got {max_pixels!r}")
    return limit


def _png_shape(path):
    """(rows, columns) from a PNG's IHDR chunk, which the format requires first."""
    with open(path, "rb") as handle:
        head = handle.read(24)
    if len(head) < 24 or head[12:16] != b"IHDR":
        raise EOFError("the PNG does not start with an IHDR chunk")
    columns, rows = struct.unpack(">II", head[16:24])
    return rows, columns


@contextlib.contextmanager
def _pillow_limit(path):
    """Decode through Pillow with lensmotion's own pixel limit in charge (checked before, from the header).

    Pillow warns about images over ``PIL.Image.MAX_IMAGE_PIXELS`` (the warning is dropped: the file passed
    :data:`MAX_PIXELS`) and refuses those over twice that, a refusal said in words here.
    """
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            yield
    except Image.DecompressionBombError:
        limit = Image.MAX_IMAGE_PIXELS
        raise _Refused(f"{path}: cannot read image; Pillow refuses images of more than {2 * limit:,} pixels "
                       f"(PIL.Image.MAX_IMAGE_PIXELS = {limit:,}, doubled), a guard against decompression bombs; "
                       "raise it to read this PNG") from None


def _read_png(path, max_pixels):
    import imageio.v3 as iio

    with open(path, "rb") as handle:
        handle.seek(max(0, path.stat().st_size - len(_PNG_END)))
        if handle.read() != _PNG_END:
            raise EOFError("the PNG does not end with an IEND chunk")
    _check_pixels(path, _png_shape(path), 1, max_pixels)
    with _pillow_limit(path):
        image = iio.imread(path)
    white = None if image.dtype.kind == "f" else int(np.iinfo(image.dtype).max)
    return image, image.ndim == 3, white, f"{image.dtype.itemsize * 8}-bit PNG"


class _MissingPackageError(ValueError):
    """Reading the file needs a package that is not installed (the message names it and how to install it)."""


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


def _check_extents(path, pages):
    """Refuse a TIFF whose strips or tiles run past its end (a truncated file; JPEG would decode it silently)."""
    size = path.stat().st_size
    for page in pages:
        if page is None:
            continue
        for offset, count in zip(page.dataoffsets, page.databytecounts):
            if count and offset + count > size:
                raise EOFError(f"image data run to byte {offset + count}, past the end of the file ({size} bytes)")


def _tiff_white_level(page, dtype):
    """(white level, where it comes from) of integer samples: declared maximum, packed bit count or sample size."""
    bits = int(page.bitspersample)
    white, source = int(np.iinfo(dtype).max), f"{bits}-bit samples"
    if bits < dtype.itemsize * 8:
        white, source = 2 ** bits - 1, f"BitsPerSample={bits}"
    for code, name in ((281, "MaxSampleValue"), (340, "SMaxSampleValue")):
        tag = page.tags.get(code)
        if tag is not None:
            declared = int(np.max(np.atleast_1d(np.asarray(tag.value))))
            if declared < white:
                white, source = declared, f"{name}={declared}"
    return white, source


def _read_tiff(path, max_pixels):
    import tifffile

    with _quiet_tifffile(), tifffile.TiffFile(path) as tiff:
        if not tiff.pages:
            raise ValueError("no image pages")
        page = tiff.pages[0]
        if _TAG_DNG_VERSION in page.tags:
            raise _Refused(f"{path}: is a DNG camera raw file (it has a DNGVersion tag); name it .dng to read its "
                           "raw data through rawpy")
        if page.subfiletype & 1:
            raise _Refused(f"{path}: its first image is a reduced-resolution preview, as in a camera raw file "
                           "(NEF, ARW, ...); name the file with its raw extension, or export a monochrome TIFF")
        photometric = page.photometric
        if photometric == _PHOTOMETRIC_CFA:
            raise _Refused(f"{path}: holds a colour filter array (Bayer) mosaic from a colour camera; lensmotion "
                           f"expects monochrome data and reads mosaics only from camera raw files "
                           f"({', '.join(RAW_EXTENSIONS[:4])}, ...) with raw='mosaic' or raw='green'")
        series = tiff.series[0] if tiff.series else None
        _check_pixels(path, series.shape if series is not None else page.shape, page.samplesperpixel, max_pixels)
        _check_extents(path, series.pages if series is not None else [page])
        try:
            image = tiff.asarray()
        except (ValueError, NotImplementedError) as error:  # tifffile says "... requires the 'imagecodecs' package"
            if "requires" in str(error) and "package" in str(error):
                compression = getattr(page.compression, "name", str(page.compression))
                need = (f"compressed with {compression}, which needs" if compression != "NONE" else
                        f"packed {page.bitspersample}-bit samples, which need")
                raise _MissingPackageError(f"{path}: {need} the imagecodecs package (pip install imagecodecs); "
                                           "it is not installed") from None
            raise
        if image.dtype.kind == "f":
            white, source = None, "floating-point data"
        elif image.dtype.kind == "b":
            white, source = 1, "1-bit samples"
        else:
            white, source = _tiff_white_level(page, image.dtype)
        if photometric == tifffile.PHOTOMETRIC.PALETTE and page.colormap is not None and image.ndim == 2:
            image = np.moveaxis(np.asarray(page.colormap)[:, image], 0, -1)  # indices -> 16-bit RGB
            white, source = int(np.iinfo(image.dtype).max), f"{image.dtype.itemsize * 8}-bit colour map"
        elif photometric in _COLOUR_PHOTOMETRICS and page.planarconfig == tifffile.PLANARCONFIG.SEPARATE:
            image = np.moveaxis(image, -3, -1)  # one plane per channel -> channels last
    return image, photometric in _COLOUR_PHOTOMETRICS, white, source


class _Refused(ValueError):
    """A readable file lensmotion refuses; the message says why (raised as it is, not as 'corrupt')."""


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


def _import_rawpy(path):
    try:
        import rawpy
    except ImportError:
        raise _MissingPackageError(f"{path}: reading camera raw files needs the rawpy package (LibRaw; "
                                   "pip install rawpy); it is not installed") from None
    return rawpy


@contextlib.contextmanager
def _libraw_messages(path):
    """Collect what LibRaw prints on the C stderr about ``path`` (``'<path>: Unexpected end of file'``).

    The lines naming the file are kept for lensmotion's error message, anything else written to stderr meanwhile
    (another thread) is passed on.
    """
    messages = []
    prefix = f"{path}: "
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to catch (a daemon): nothing LibRaw prints can show either
        yield messages
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield messages
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            others = []
            for line in sink.read().decode("utf-8", "replace").splitlines():
                if line.startswith(prefix):
                    messages.append(line[len(prefix):])
                else:
                    others.append(line)
            if others:
                print("\n".join(others), file=sys.stderr)


def _check_dng(path):
    import tifffile

    try:
        with _quiet_tifffile(), tifffile.TiffFile(path) as tiff:
            is_dng = bool(tiff.pages) and _TAG_DNG_VERSION in tiff.pages[0].tags
    except _READ_ERRORS as error:
        raise ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not a DNG "
                         f"({type(error).__name__}: {error})") from None
    if not is_dng:
        raise _Refused(f"{path}: is a TIFF file without a DNGVersion tag, not a DNG as its .dng extension says; "
                       "rename it to .tif")


def _libraw_error(path, error, messages, rawpy):
    detail = error.args[0] if error.args else type(error).__name__
    detail = detail.decode("utf-8", "replace") if isinstance(detail, bytes) else str(detail)
    said = "; ".join(dict.fromkeys(messages + [detail]))
    version = ".".join(map(str, rawpy.libraw_version))
    return ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not a raw format LibRaw "
                      f"{version} reads (LibRaw: {said})")


def _cfa_cell(colors, period, path):
    """The colour indices of the filter's repeating cell at the visible area's origin; check that it repeats."""
    if period is None:
        raise ValueError(f"{path}: LibRaw reports a colour raw but no colour filter pattern")
    rows, cols = period
    cell = colors[:rows, :cols]
    tiled = np.tile(cell, (-(-colors.shape[0] // rows), -(-colors.shape[1] // cols)))
    if cell.shape != (rows, cols) or not np.array_equal(tiled[:colors.shape[0], :colors.shape[1]], colors):
        raise ValueError(f"{path}: LibRaw reports a colour filter that does not repeat every {rows}x{cols} pixels")
    return cell


def _read_raw(path, suffix, colour, raw, max_pixels):
    """A camera raw file through rawpy (LibRaw): (image, ImageInfo)."""
    if suffix == ".dng":
        _check_dng(path)
    rawpy = _import_rawpy(path)
    try:
        with _libraw_messages(path) as messages, rawpy.imread(str(path)) as handle:
            stack = handle.raw_type == rawpy.RawType.Stack
            visible = handle.raw_image_visible
            _check_pixels(path, visible.shape[:2], 1, max_pixels)
            data = np.array(visible)  # a copy: LibRaw frees its buffer on close
            colours = handle.num_colors
            desc = handle.color_desc.decode("ascii", "replace")
            period = None if stack or handle.raw_pattern is None else handle.raw_pattern.shape
            sites = None if stack or colours == 1 else np.array(handle.raw_colors_visible)
            black = [float(level) for level in handle.black_level_per_channel]
            white = int(handle.white_level)
    except rawpy.LibRawError as error:
        raise _libraw_error(path, error, messages, rawpy) from None
    if data.size and suffix == ".dng" and data.max() > white:
        raise ValueError(f"{path}: holds raw values up to {data.max()} but its WhiteLevel is {white}; the file is "
                         "inconsistent (wrong bit depth or corrupt), refused rather than read above its white level")
    white_from = "DNG WhiteLevel (LibRaw)" if suffix == ".dng" else "LibRaw's white level for this camera"
    base = dict(format="raw", white_level=white, white_level_from=white_from)
    if stack:  # a linear (demosaiced) DNG: one sample per colour per pixel
        if colours != 3:
            raise ValueError(f"{path}: linear raw with {colours} colours; lensmotion reads 1 (monochrome) or 3 (RGB)")
        if colour != "luminance":
            raise ValueError(f"{path}: linear (already demosaiced) colour raw, {data.shape[0]}x{data.shape[1]} RGB; "
                             "lensmotion expects monochrome data (read with colour='luminance' for the Rec. 709 "
                             "luminance of the camera's RGB)")
        image = _to_monochrome(data[..., :3], path, colour)
        level = float(np.dot(LUMINANCE_WEIGHTS, black[:3]))
        return image, ImageInfo(shape=image.shape, dtype=image.dtype, kind="luminance", black_level=level, **base)
    if colours == 1:
        if raw == "green":
            raise ValueError(f"{path}: monochrome raw (no colour filter), so it has no green sites; read it without "
                             "raw='green' for the full-resolution image")
        return data, ImageInfo(shape=data.shape, dtype=data.dtype, kind="monochrome", black_level=black[0], **base)
    cell = _cfa_cell(sites, period, path)
    letters = [[desc[index] if index < len(desc) else "?" for index in row] for row in cell]
    pattern = "/".join("".join(row) for row in letters) if cell.shape != (2, 2) else "".join(sum(letters, []))
    if raw == "refuse":
        raise ValueError(f"{path}: colour mosaic ({pattern} colour filter array) from a colour camera; lensmotion "
                         "expects monochrome data. Read it with raw='mosaic' for the undemosaiced sensor values "
                         "(each pixel sees one colour) or raw='green' for the two green sites of each 2x2 cell "
                         "averaged (half resolution)")
    levels = tuple(tuple(black[index] for index in row) for row in cell)
    if raw == "mosaic":
        uniform = levels[0][0] if len(set(sum(levels, ()))) == 1 else None
        return data, ImageInfo(shape=data.shape, dtype=data.dtype, kind="mosaic", black_level=uniform,
                               cfa_pattern=pattern, cfa_black_levels=levels, **base)
    greens = [(row, col) for row in range(cell.shape[0]) for col in range(cell.shape[1]) if letters[row][col] == "G"]
    if cell.shape != (2, 2) or len(greens) != 2:
        raise ValueError(f"{path}: raw='green' needs a 2x2 Bayer filter with two green sites per cell; this one "
                         f"repeats as {pattern}; read it with raw='mosaic'")
    rows, cols = data.shape[0] // 2, data.shape[1] // 2
    total = sum(data[r::2, c::2][:rows, :cols].astype(np.int32) for r, c in greens)
    image = np.rint(total / 2).astype(data.dtype)
    level = float(np.mean([levels[r][c] for r, c in greens]))
    return image, ImageInfo(shape=image.shape, dtype=image.dtype, kind="green", black_level=level, **base)


def _open_checked(path, *, reading=True):
    path = Path(path)
    if path.is_dir():
        input_file(path, "image file")
    suffix = _extension(path, reading=reading)
    path = input_file(path, "image file")
    return path, suffix


def _corrupt(path, suffix, error):
    what = "a PNG" if suffix == ".png" else "a TIFF"
    return ValueError(f"{path}: cannot read image; the file is corrupt, truncated or not {what} "
                      f"({type(error).__name__}: {error})")


#: What decoding a broken file raises. tifffile, imagecodecs, Pillow and imageio raise OSError, ValueError, KeyError,
#: EOFError or RuntimeError on most corrupt files, but a corrupt header also makes them divide by zero, compare a
#: tuple with an int (TypeError), fail an internal assert or ask numpy for an impossible array (MemoryError): every
#: exception from decoding is reported as a corrupt file, naming it, except a missing package (ImportError).
_READ_ERRORS = Exception


def _load(path, colour, raw, max_pixels):
    if colour not in ("refuse", "luminance"):
        raise ValueError(f"colour must be 'refuse' or 'luminance', got {colour!r}")
    if raw not in _RAW_OPTIONS:
        raise ValueError(f"raw must be one of {', '.join(map(repr, _RAW_OPTIONS))}, got {raw!r}")
    max_pixels = _check_max_pixels(max_pixels)
    path, suffix = _open_checked(path)
    _check_content(path, suffix)
    if suffix in RAW_EXTENSIONS:
        image, info = _read_raw(path, suffix, colour, raw, max_pixels)
    else:
        reader = _read_png if suffix == ".png" else _read_tiff
        try:
            image, colour_file, white, white_from = reader(path, max_pixels)
        except (_MissingPackageError, _Refused, ImportError):
            raise
        except _READ_ERRORS as error:
            raise _corrupt(path, suffix, error) from None
        image = np.asarray(image)
        if white is not None and image.size and image.max() > white:
            raise ValueError(f"{path}: holds values up to {image.max()} but declares a maximum of {white} "
                             f"({white_from}); the file is inconsistent (mislabelled bit depth or corrupt), refused "
                             "rather than read above its white level")
        kind = "monochrome"
        if colour_file or (suffix == ".png" and image.ndim == 3):
            image = _to_monochrome(image, path, colour)
            kind = "luminance"
        info = ImageInfo(format="png" if suffix == ".png" else "tiff",
                         shape=image.shape, dtype=image.dtype, kind=kind, white_level=white,
                         white_level_from=white_from)
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"{path}: expected a 2D image or a stack of them, got shape {image.shape}")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"{path}: image contains NaN or infinite values")
    return path, image, info


def is_colour(path, *, max_pixels=MAX_PIXELS):
    """Whether an image file holds colour (RGB, RGBA, palette, YCbCr, CMYK, a colour raw) rather than monochrome data.

    Reads only the file's header (a raw file is opened by LibRaw).

    Parameters
    ----------
    path : str or os.PathLike
        ``.png``, ``.tif``, ``.tiff`` or camera raw (:data:`RAW_EXTENSIONS`) file.
    max_pixels : int, optional
        A PNG with more pixels than this is refused, as by :func:`read_image` (default :data:`MAX_PIXELS`).

    Returns
    -------
    bool

    Raises
    ------
    ValueError
        As :func:`read_image`, for a file that is not what its extension says, corrupt, or too large.
    """
    max_pixels = _check_max_pixels(max_pixels)
    path, suffix = _open_checked(path)
    _check_content(path, suffix)
    if suffix in RAW_EXTENSIONS:
        if suffix == ".dng":
            _check_dng(path)
        rawpy = _import_rawpy(path)
        try:
            with _libraw_messages(path) as messages, rawpy.imread(str(path)) as handle:
                return handle.raw_type == rawpy.RawType.Stack or handle.num_colors > 1
        except rawpy.LibRawError as error:
            raise _libraw_error(path, error, messages, rawpy) from None
    try:
        if suffix == ".png":
            import imageio.v3 as iio

            _check_pixels(path, _png_shape(path), 1, max_pixels)
            with _pillow_limit(path):
                return len(iio.improps(path).shape) == 3
        import tifffile

        with _quiet_tifffile(), tifffile.TiffFile(path) as tiff:
            return bool(tiff.pages) and tiff.pages[0].photometric in _COLOUR_PHOTOMETRICS + (_PHOTOMETRIC_CFA,)
    except (_Refused, ImportError):
        raise
    except _READ_ERRORS as error:
        raise _corrupt(path, suffix, error) from None


def read_image(path, *, colour="refuse", raw="refuse", sidecar="read", max_pixels=MAX_PIXELS):
    """Read a monochrome PNG, TIFF or camera raw file and its metadata sidecar.

    Parameters
    ----------
    path : str or os.PathLike
        ``.png``, ``.tif``, ``.tiff`` or camera raw (:data:`RAW_EXTENSIONS`, read through rawpy/LibRaw) file.
    colour : {'refuse', 'luminance'}, optional
        What to do with a colour file: raise (default) or convert to Rec. 709 luminance in the file's dtype
        (rounded for integer files). A colour raw's mosaic is not colour data in this sense: see ``raw``.
    raw : {'refuse', 'mosaic', 'green'}, optional
        What to do with a colour camera's raw mosaic (a Bayer or other colour filter array): raise (default);
        return the undemosaiced mosaic, every pixel the value of its own colour site (:func:`image_info` gives
        the pattern); or return the mean of the two green sites of each 2x2 Bayer cell (half the rows and
        columns, rounded half to even; an odd last row or column is dropped). Ignored for monochrome raws
        (except that ``'green'`` is refused: there are no green sites) and for PNG/TIFF.
    sidecar : {'read', 'ignore'}, optional
        Read ``<path>.json`` (default) or skip it and return ``{}`` (read it with :func:`read_metadata`).
    max_pixels : int, optional
        Most pixels read (every page of a TIFF stack counted), checked from the file's header before decoding
        (default :data:`MAX_PIXELS`); a file claiming more is refused.

    Returns
    -------
    image : (M, N) or (P, M, N) ndarray
        Pixel values exactly as stored (uint8, uint16, float32 or float64); a multi-page TIFF gives a stack.
        Packed 9-15-bit TIFF samples give uint16. Raw files give LibRaw's ``raw_image_visible`` (the visible
        area, in sensor orientation), uint16, linear, not demosaiced, black level not subtracted.
        :func:`image_info` gives the white and black levels.
    metadata : dict
        Contents of ``<path>.json``, or ``{}`` when there is none.

    Raises
    ------
    ValueError
        Unknown extension, a file whose content is not what its extension says, corrupt or truncated file
        (whatever the decoder raised is named in the message), more than ``max_pixels`` pixels, colour data with
        ``colour='refuse'``, a colour raw mosaic with ``raw='refuse'``, values above the maximum the file
        declares, NaN or infinite values, an unreadable sidecar, or rawpy missing for a raw file.
    FileNotFoundError
        If ``path`` does not exist.
    """
    if sidecar not in ("read", "ignore"):
        raise ValueError(f"sidecar must be 'read' or 'ignore', got {sidecar!r}")
    path, image, _ = _load(path, colour, raw, max_pixels)
    return image, read_metadata(path) if sidecar == "read" else {}


def read_image_shape(path):
    """``(rows, cols)`` of a PNG or TIFF from its header, without reading the pixels (to size work before it runs).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    (int, int)

    Raises
    ------
    ValueError
        If the file is not a PNG or TIFF whose header can be read.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as image:
                cols, rows = image.size
                return rows, cols
        if suffix in (".tif", ".tiff"):
            import tifffile

            with tifffile.TiffFile(path) as tiff:
                shape = tiff.pages[0].shape
                return (int(shape[0]), int(shape[1])) if len(shape) >= 2 else (1, int(shape[0]))
    except Exception as error:  # noqa: BLE001 - any header failure means the shape is unknown
        raise ValueError(f"{path}: cannot read the image header ({type(error).__name__}: {error})") from None
    raise ValueError(f"{path}: the shape of {suffix or 'extension-less'} files is not read from a header")


def image_info(path, *, colour="refuse", raw="refuse", max_pixels=MAX_PIXELS):
    """Describe what :func:`read_image` returns for ``path`` with the same options: levels and colour layout.

    Reads the file (the values are checked the same way), not its sidecar.

    Parameters
    ----------
    path : str or os.PathLike
        An image file :func:`read_image` reads.
    colour, raw : str, optional
        As for :func:`read_image`.
    max_pixels : int, optional
        As for :func:`read_image`.

    Returns
    -------
    ImageInfo
        ``white_level`` (and ``significant_bits``), ``black_level``, ``kind`` and, for a raw mosaic, the colour
        pattern and per-site black levels. Subtract the black level and divide by ``white_level - black_level``
        for data on a 0..1 scale, e.g. ``(image - info.black_level) / (info.white_level - info.black_level)``.

    Raises
    ------
    ValueError, FileNotFoundError
        As :func:`read_image`.
    """
    return _load(path, colour, raw, max_pixels)[2]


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
        largest = np.abs(image).max() if image.size else 0
        if largest > np.finfo(target).max:
            raise ValueError(f"{path}: values up to {largest} overflow {target}; rescale explicitly before writing "
                             "(no clipping is done)")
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
    """Write a monochrome image and its metadata sidecar, both atomically and as a pair.

    Both are written and fsynced in full beside their targets, then the sidecar is renamed into place and the
    image last (:func:`~lensmotion.atomic.atomic_paths`): a reader never finds the new image with the old
    sidecar, and a failure or interrupt before the image's rename puts the old sidecar back.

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
    with atomic_paths(path, sidecar_path(path)) as (temporary_image, temporary_sidecar):
        if suffix == ".png":
            import imageio.v3 as iio

            iio.imwrite(temporary_image, data, extension=".png")
        else:
            import tifffile

            tifffile.imwrite(temporary_image, data, photometric="minisblack")
        temporary_sidecar.write_text(text + "\n", encoding="utf-8")
