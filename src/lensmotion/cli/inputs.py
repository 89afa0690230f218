"""The image files that commands read: one policy for colour, folders and broken sidecars in every command."""

from __future__ import annotations

import sys

from lensmotion.cli import CliError

__all__ = ["read_input_image", "note_colour"]


def note_colour(path, command):
    """Say on stderr that a colour file is read as its Rec. 709 luminance (see :mod:`lensmotion.image_io`).

    Parameters
    ----------
    path : str or os.PathLike
        An image file.
    command : str
        The sub-command, for the message.
    """
    from lensmotion.image_io import LUMINANCE_WEIGHTS, is_colour

    if is_colour(path):
        weights = " + ".join(f"{w} {c}" for w, c in zip(LUMINANCE_WEIGHTS, "RGB"))
        print(f"lensmotion {command}: note: {path} is a colour image; using its Rec. 709 luminance {weights} "
              "(channels taken as linear), on the file's own scale", file=sys.stderr)


def read_input_image(path, what, command, *, sidecar="required"):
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

    Returns
    -------
    image : (M, N) ndarray
        Pixel values in the file's dtype.
    metadata : dict
        The sidecar's content (``{}`` without one).
    """
    from lensmotion.image_io import read_image, read_metadata

    try:
        note_colour(path, command)
        image, _ = read_image(path, colour="luminance", sidecar="ignore")
    except (FileNotFoundError, IsADirectoryError) as error:
        raise CliError(f"{error} (the {what} image)") from None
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
