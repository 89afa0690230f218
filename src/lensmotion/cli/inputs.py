"""The image files that commands read: one policy for colour, folders and broken sidecars in every command."""

from __future__ import annotations

import sys

from lensmotion.cli import CliError

__all__ = ["read_input_image", "note_colour", "add_raw_option"]


def add_raw_option(parser):
    """Add ``--raw {refuse,mosaic,green}``: how a colour camera raw file (a Bayer DNG, CR2, NEF, ...) is read."""
    parser.add_argument("--raw", choices=("refuse", "mosaic", "green"), default="refuse",
                        help="a colour camera raw file (Bayer mosaic) is refused (default), read as its "
                             "undemosaiced mosaic, or as the mean of its two green sites per 2x2 cell at half "
                             "resolution; a monochrome raw is read as it is")


def note_colour(path, command, raw="refuse"):
    """Say on stderr how a colour file is read: as its Rec. 709 luminance, or a colour raw's mosaic or green sites
    (see :mod:`lensmotion.image_io`).

    Parameters
    ----------
    path : str or os.PathLike
        An image file.
    command : str
        The sub-command, for the message.
    raw : {'refuse', 'mosaic', 'green'}, optional
        How a colour raw file is read (``--raw``).
    """
    from pathlib import Path

    from lensmotion.image_io import LUMINANCE_WEIGHTS, RAW_EXTENSIONS, image_info, is_colour

    if Path(path).suffix.lower() in RAW_EXTENSIONS:
        if raw != "refuse":
            kind = image_info(path, raw="mosaic")
            what = ("its undemosaiced mosaic" if raw == "mosaic"
                    else "the mean of the two green sites of each 2x2 cell, at half resolution")
            print(f"lensmotion {command}: note: {path} is a colour raw ({kind.cfa_pattern or 'mosaic'}); using "
                  f"{what} (--raw {raw}), black level {kind.black_level} not subtracted", file=sys.stderr)
        return
    if is_colour(path):
        weights = " + ".join(f"{w} {c}" for w, c in zip(LUMINANCE_WEIGHTS, "RGB"))
        print(f"lensmotion {command}: note: {path} is a colour image; using its Rec. 709 luminance {weights} "
              "(channels taken as linear), on the file's own scale", file=sys.stderr)


def read_input_image(path, what, command, *, sidecar="required", raw="refuse"):
    """Read a monochrome (or colour, as luminance) image file named on the command line.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str
        What the image is ("reference", "capture", "input"), for messages.
    command : str
        The sub-command, for messages.
    sidecar : {'required', 'optional'}, optional
        'required': a broken sidecar is an error; 'optional': the command needs no metadata, so a broken
        sidecar is reported as a warning and ``{}`` is returned.
    raw : {'refuse', 'mosaic', 'green'}, optional
        How a colour camera raw file is read (``--raw``; default: refused with a message saying how).

    Returns
    -------
    image : (M, N) ndarray
        Pixel values in the file's dtype.
    metadata : dict
        The sidecar's content (``{}`` without one).
    """
    from lensmotion.image_io import read_image, read_metadata

    try:
        note_colour(path, command, raw)
        image, _ = read_image(path, colour="luminance", raw=raw, sidecar="ignore")
    except (FileNotFoundError, IsADirectoryError) as error:
        raise CliError(f"{error} (the {what} image)") from None
    except ValueError as error:
        if raw == "refuse" and "colour mosaic" in str(error):
            raise CliError(f"{error}; on the command line: --raw mosaic or --raw green") from None
        raise
    if image.ndim != 2:
        raise CliError(f"{path}: the {what} must be one monochrome image, got shape {image.shape}")
    try:
        metadata = read_metadata(path)
    except ValueError as error:
        if sidecar == "required":
            raise
        print(f"lensmotion {command}: warning: {error}; ignored (this run needs no metadata)", file=sys.stderr)
        metadata = {}
    return image, metadata
