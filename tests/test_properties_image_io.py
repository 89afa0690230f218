"""Property tests of lensmotion.image_io: mutated PNG and TIFF files read as an array or raise ValueError only."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
import tifffile
from hypothesis import given
from hypothesis import strategies as st

from lensmotion import image_io
from lensmotion.image_io import read_image

IMAGE = (np.arange(12 * 10, dtype=np.uint32).reshape(12, 10) * 541 % 65536).astype(np.uint16)


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    """The bytes of small valid 16-bit files: a PNG, a plain TIFF and a Deflate-compressed TIFF."""
    import imageio.v3 as iio

    folder = tmp_path_factory.mktemp("originals")
    iio.imwrite(folder / "a.png", IMAGE)
    tifffile.imwrite(folder / "a.tif", IMAGE, photometric="minisblack")
    tifffile.imwrite(folder / "z.tif", IMAGE, photometric="minisblack", compression="zlib")
    return {name: (folder / name).read_bytes() for name in ("a.png", "a.tif", "z.tif")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("mutated")


#: One edit of a file: (kind, position, value); positions are taken modulo the file's length, and the header (the
#: first 320 bytes: PNG IHDR, TIFF IFD and tag values) is hit more often than the pixel data.
EDITS = st.tuples(st.sampled_from(["flip", "byte", "word", "insert", "delete"]),
                  st.integers(min_value=0, max_value=320) | st.integers(min_value=0, max_value=10_000),
                  st.integers(min_value=0, max_value=2 ** 32 - 1))


def mutate(content, edits, keep):
    data = bytearray(content)
    for kind, position, value in edits:
        position %= max(1, len(data))
        if kind == "flip" and data:
            data[position] ^= 1 << (value % 8)
        elif kind == "byte" and data:
            data[position] = value % 256
        elif kind == "word":
            data[position:position + 4] = value.to_bytes(4, "little" if value % 2 else "big")
        elif kind == "insert":
            data[position:position] = value.to_bytes(4, "little")[: 1 + value % 4]
        elif kind == "delete":
            del data[position:position + 1 + value % 16]
    return bytes(data if keep is None else data[:keep])


def with_png_checksums(content):
    """``content`` with the CRC of every whole PNG chunk recomputed, so that edits reach the decoder."""
    data = bytearray(content)
    position = 8
    while position + 12 <= len(data):
        length = int.from_bytes(data[position:position + 4], "big")
        end = position + 8 + length
        if end + 4 > len(data):
            break
        data[end:end + 4] = zlib.crc32(data[position + 4:end]).to_bytes(4, "big")
        position = end + 4
    return bytes(data)


def _read_or_value_error(function, path, **options):
    """``function(path)``; any exception but ValueError (MemoryError included) fails the test."""
    try:
        result = function(path, **options)
    except ValueError as error:
        assert str(path) in str(error), error
        return None
    return result


@given(st.sampled_from(["a.png", "a.tif", "z.tif"]), st.lists(EDITS, min_size=1, max_size=4),
       st.none() | st.integers(min_value=0, max_value=600), st.booleans())
def test_a_mutated_file_gives_an_array_or_a_value_error(originals, scratch, name, edits, keep, checksums):
    content = mutate(originals[name], edits, keep)
    if checksums and name.endswith(".png"):
        content = with_png_checksums(content)
    path = scratch / f"mutated{name[-4:]}"
    path.write_bytes(content)
    result = _read_or_value_error(read_image, path, sidecar="ignore")
    if result is not None:
        image, metadata = result
        assert isinstance(image, np.ndarray) and image.ndim in (2, 3) and image.size > 0 and metadata == {}
    colour = _read_or_value_error(image_io.is_colour, path)
    assert colour in (None, True, False)


@given(st.sampled_from(["a.png", "a.tif", "z.tif"]), st.integers(min_value=0, max_value=2 ** 32 - 1),
       st.integers(min_value=0, max_value=2 ** 32 - 1))
def test_any_claimed_image_size_gives_an_array_or_a_value_error(originals, scratch, name, rows, columns):
    """The header's width and height overwritten (PNG IHDR, checksum fixed; TIFF ImageWidth and ImageLength)."""
    data = bytearray(originals[name])
    if name.endswith(".png"):
        data[16:24] = columns.to_bytes(4, "big") + rows.to_bytes(4, "big")
        content = with_png_checksums(data)
    else:
        path = scratch / name
        path.write_bytes(originals[name])
        with tifffile.TiffFile(path) as tiff:
            offsets = [tiff.pages[0].tags[code].valueoffset for code in (256, 257)]
        for offset, value in zip(offsets, (columns, rows)):
            data[offset:offset + 4] = value.to_bytes(4, "little")
        content = bytes(data)
    path = scratch / f"sized{name[-4:]}"
    path.write_bytes(content)
    result = _read_or_value_error(read_image, path, sidecar="ignore")
    if result is not None:
        assert result[0].size <= image_io.MAX_PIXELS
    _read_or_value_error(image_io.is_colour, path)
