"""Camera files as users have them: packed 12-bit and compressed TIFF, DNG raw files through rawpy (LibRaw), and
files that are not what their name says.

Every read is compared with the exact values written (or, for lossy JPEG, with an independent decoder). The DNG
files are written here with tifffile (DNG is TIFF with DNG tags) and read back through LibRaw, a separate
implementation, so a wrong tag or a wrong read shows as wrong values.
"""

import struct
import zlib

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

from lensmotion import image_io
from lensmotion.image_io import image_info, is_colour, read_image, write_image

RNG = np.random.default_rng(20240611)


@pytest.fixture
def rawpy():
    return pytest.importorskip("rawpy", reason="rawpy (LibRaw) is not installed: pip install rawpy")


def pack(values, bits):
    """Pack unsigned ``values`` (rows, cols) as TIFF does: MSB first, each row padded to a whole byte."""
    rows, cols = values.shape
    bit_planes = (values[..., None].astype(np.uint32) >> np.arange(bits - 1, -1, -1, dtype=np.uint32)) & 1
    bit_rows = bit_planes.reshape(rows, cols * bits).astype(np.uint8)
    pad = -(cols * bits) % 8
    bit_rows = np.pad(bit_rows, ((0, 0), (0, pad)))
    return np.packbits(bit_rows, axis=1).tobytes()


def write_tiff_by_hand(path, strips, width, height, rows_per_strip, bits, compression, extra=()):
    """A minimal little-endian monochrome TIFF whose strips are given as bytes (already packed and compressed)."""
    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, bits), (259, 3, 1, compression),
               (262, 3, 1, 1), (277, 3, 1, 1), (278, 4, 1, rows_per_strip), *extra]
    data_start = 8
    offsets, position = [], data_start
    for strip in strips:
        offsets.append(position)
        position += len(strip) + len(strip) % 2
    ifd_at = position
    count = len(strips)
    arrays_at = ifd_at + 2 + 12 * (len(entries) + 2) + 4
    if count == 1:
        entries += [(273, 4, 1, offsets[0]), (279, 4, 1, len(strips[0]))]
        arrays = b""
    else:
        entries += [(273, 4, count, arrays_at), (279, 4, count, arrays_at + 4 * count)]
        arrays = struct.pack(f"<{count}I", *offsets) + struct.pack(f"<{count}I", *map(len, strips))
    ifd = struct.pack("<H", len(entries))
    for tag, kind, number, value in sorted(entries):
        packed = struct.pack("<HH", value, 0) if kind == 3 and number == 1 else struct.pack("<I", value)
        ifd += struct.pack("<HHI", tag, kind, number) + packed
    ifd += struct.pack("<I", 0)
    body = b"".join(strip + b"\x00" * (len(strip) % 2) for strip in strips)
    path.write_bytes(b"II*\x00" + struct.pack("<I", ifd_at) + body + ifd + arrays)


# ------------------------------------------------------------------------------------------------ packed 12 bit


@pytest.mark.parametrize("width", [64, 37])  # 37 columns: rows end half-way through a byte and are padded
def test_packed_12_bit_tiff_reads_the_stored_values(tmp_path, width):
    values = RNG.integers(0, 4096, (29, width), dtype=np.uint16)
    values[0, :2] = 0, 4095
    tifffile.imwrite(tmp_path / "p12.tif", values, bitspersample=12, photometric="minisblack")
    with tifffile.TiffFile(tmp_path / "p12.tif") as tiff:
        page = tiff.pages[0]
        assert page.bitspersample == 12
        start, size = page.dataoffsets[0], sum(page.databytecounts)
    stored = (tmp_path / "p12.tif").read_bytes()[start:start + size]
    assert stored == pack(values, 12), "the file is packed as TIFF specifies (checked by hand, not by a codec)"
    image, _ = read_image(tmp_path / "p12.tif")
    assert image.dtype == np.uint16
    np.testing.assert_array_equal(image, values)
    info = image_info(tmp_path / "p12.tif")
    assert (info.white_level, info.significant_bits, info.white_level_from) == (4095, 12, "BitsPerSample=12")
    assert info.kind == "monochrome" and info.black_level is None and info.format == "tiff"


def test_packed_samples_without_imagecodecs_name_the_package(tmp_path):
    import subprocess
    import sys

    tifffile.imwrite(tmp_path / "p12.tif", np.zeros((4, 6), np.uint16), bitspersample=12)
    script = ("import sys; sys.modules['imagecodecs'] = None\n"
              "from lensmotion.image_io import read_image\n"
              f"read_image({str(tmp_path / 'p12.tif')!r})")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode != 0
    assert "packed 12-bit samples, which need the imagecodecs package (pip install imagecodecs)" in result.stderr


@pytest.mark.parametrize("compression", [8, 5])  # Deflate (stdlib zlib writes it), LZW
@pytest.mark.parametrize("bits", [12, 10, 14])
def test_packed_compressed_tiffs_written_by_hand_are_read_exactly(tmp_path, compression, bits):
    import imagecodecs

    width, height, rows_per_strip = 45, 22, 8
    values = RNG.integers(0, 2 ** bits, (height, width), dtype=np.uint16)
    encode = zlib.compress if compression == 8 else imagecodecs.lzw_encode
    strips = [encode(pack(values[top:top + rows_per_strip], bits)) for top in range(0, height, rows_per_strip)]
    path = tmp_path / "packed.tif"
    write_tiff_by_hand(path, strips, width, height, rows_per_strip, bits, compression)
    image, _ = read_image(path)
    np.testing.assert_array_equal(image, values)
    assert image_info(path).white_level == 2 ** bits - 1


def test_12_bit_data_in_16_bit_samples_are_read_as_stored(tmp_path):
    values = RNG.integers(0, 4096, (16, 24), dtype=np.uint16)
    tifffile.imwrite(tmp_path / "plain.tif", values)
    tifffile.imwrite(tmp_path / "msb.tif", values << 4)  # "MSB-aligned": the camera shifted the 12 bits up
    tifffile.imwrite(tmp_path / "max.tif", values, extratags=[(281, "H", 1, 4095, True)])
    tifffile.imwrite(tmp_path / "smax.tif", values, extratags=[(340, "H", 1, 4095, True)])
    for name, expected, white, source in [("plain.tif", values, 65535, "16-bit samples"),
                                          ("msb.tif", values << 4, 65535, "16-bit samples"),
                                          ("max.tif", values, 4095, "MaxSampleValue=4095"),
                                          ("smax.tif", values, 4095, "SMaxSampleValue=4095")]:
        image, _ = read_image(tmp_path / name)
        assert image.dtype == np.uint16
        np.testing.assert_array_equal(image, expected, err_msg=f"{name}: never rescaled")
        info = image_info(tmp_path / name)
        assert (info.white_level, info.white_level_from) == (white, source), name
    assert image_info(tmp_path / "max.tif").significant_bits == 12


@pytest.mark.parametrize("tag, name", [(281, "MaxSampleValue"), (340, "SMaxSampleValue")])
def test_values_above_the_declared_maximum_are_refused(tmp_path, tag, name):
    values = np.full((8, 8), 100, np.uint16)
    values[3, 4] = 4096
    tifffile.imwrite(tmp_path / "wrong.tif", values, extratags=[(tag, "H", 1, 4095, True)])
    message = f"holds values up to 4096 but declares a maximum of 4095 \\({name}=4095\\).*refused"
    with pytest.raises(ValueError, match=message):
        read_image(tmp_path / "wrong.tif")
    with pytest.raises(ValueError, match=message):
        image_info(tmp_path / "wrong.tif")


# ------------------------------------------------------------------------------------------------ compressed TIFF


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("compression, predictor, tile", [
    *[(name, predictor, tile) for name in ("lzw", "zlib", "adobe_deflate")
      for predictor, tile in ((False, None), (True, None), (True, (32, 32)))],
    ("packbits", False, None), ("packbits", False, (32, 32))])
def test_compressed_tiffs_match_the_values_written_and_pillow(tmp_path, dtype, compression, predictor, tile):
    from PIL import Image

    values = RNG.integers(0, np.iinfo(dtype).max + 1, (40, 70), dtype=dtype)
    path = tmp_path / "c.tif"
    tifffile.imwrite(path, values, compression=compression, predictor=predictor, tile=tile, photometric="minisblack")
    image, _ = read_image(path)
    np.testing.assert_array_equal(image, values)
    with Image.open(path) as other:  # libtiff inside Pillow: an independent decoder
        np.testing.assert_array_equal(np.asarray(other), values)


def test_float_tiffs_with_the_floating_point_predictor(tmp_path):
    values = (RNG.standard_normal((30, 40)) * 1e3).astype(np.float32)
    tifffile.imwrite(tmp_path / "f.tif", values, compression="zlib", predictor=True)
    np.testing.assert_array_equal(read_image(tmp_path / "f.tif")[0], values)
    assert image_info(tmp_path / "f.tif").white_level is None


@pytest.mark.parametrize("writer", ["tifffile", "pillow"])
def test_jpeg_tiffs_decode_like_an_independent_decoder(tmp_path, writer):
    from PIL import Image

    y, x = np.mgrid[:64, :96]
    grey = np.clip(128 + 90 * np.sin(x / 6) * np.cos(y / 9) + RNG.normal(0, 6, x.shape), 0, 255).astype(np.uint8)
    path = tmp_path / "j.tif"
    if writer == "tifffile":
        tifffile.imwrite(path, grey, compression="jpeg", photometric="minisblack", rowsperstrip=16)
    else:
        Image.fromarray(grey).save(path, compression="jpeg")
    image, _ = read_image(path)
    assert image.dtype == np.uint8
    with Image.open(path) as other:
        np.testing.assert_array_equal(image, np.asarray(other))
    assert 0 < np.abs(image.astype(int) - grey).mean() < 6, "lossy, but the same picture"


@pytest.mark.parametrize("compression", ["lzw", "zlib", "jpeg", "packbits", "packed12"])
@pytest.mark.parametrize("fraction", [0.3, 0.8, 0.99])
def test_truncated_compressed_tiffs_give_clear_errors(tmp_path, compression, fraction, capfd):
    values = RNG.integers(0, 4096, (96, 96), dtype=np.uint16)
    if compression == "jpeg":
        tifffile.imwrite(tmp_path / "g.tif", (values >> 4).astype(np.uint8), compression="jpeg", rowsperstrip=16)
    elif compression == "packed12":
        tifffile.imwrite(tmp_path / "g.tif", values, bitspersample=12, rowsperstrip=16)
    else:
        tifffile.imwrite(tmp_path / "g.tif", values, compression=compression, rowsperstrip=16)
    content = (tmp_path / "g.tif").read_bytes()
    (tmp_path / "bad.tif").write_bytes(content[:int(len(content) * fraction)])
    with pytest.raises(ValueError, match="corrupt, truncated or not a TIFF \\("):
        read_image(tmp_path / "bad.tif")
    assert capfd.readouterr().err == ""


# ------------------------------------------------------------------------------------------------ refusals


def test_rgb_tiffs_and_rgba_pngs_are_refused_by_default(tmp_path):
    rgba = RNG.integers(0, 256, (6, 9, 4), dtype=np.uint8)
    iio.imwrite(tmp_path / "rgba.png", rgba)
    rgb16 = rgba[..., :3].astype(np.uint16) * 257
    tifffile.imwrite(tmp_path / "rgb.tif", rgb16, photometric="rgb")
    tifffile.imwrite(tmp_path / "rgba.tif", rgba, photometric="rgb", extrasamples=["unassalpha"])
    for name, channels in (("rgba.png", rgba), ("rgb.tif", rgb16), ("rgba.tif", rgba)):
        with pytest.raises(ValueError, match="colour image of shape .*expects monochrome.*colour='luminance'"):
            read_image(tmp_path / name)
        assert is_colour(tmp_path / name)
        luminance, _ = read_image(tmp_path / name, colour="luminance")
        weights = np.asarray(image_io.LUMINANCE_WEIGHTS)
        assert luminance.dtype == channels.dtype
        np.testing.assert_array_equal(luminance, np.rint(channels[..., :3].astype(float) @ weights))
        assert image_info(tmp_path / name, colour="luminance").kind == "luminance"


def test_a_cfa_tiff_that_is_not_a_dng_is_refused(tmp_path):
    tifffile.imwrite(tmp_path / "bayer.tif", np.zeros((8, 8), np.uint16), photometric=32803,
                     extratags=[(33421, "H", 2, (2, 2), True), (33422, "B", 4, (0, 1, 1, 2), True)])
    with pytest.raises(ValueError, match="colour filter array \\(Bayer\\) mosaic.*raw='mosaic'"):
        read_image(tmp_path / "bayer.tif", colour="luminance")
    assert is_colour(tmp_path / "bayer.tif")


def test_float_data_that_would_saturate_a_conversion_are_refused(tmp_path):
    values = np.array([[0.0, 1000.5], [65535.4, 70000.0]], np.float32)
    tifffile.imwrite(tmp_path / "f.tif", values)
    image, _ = read_image(tmp_path / "f.tif")
    with pytest.raises(ValueError, match=r"values span \[0.0, 70000.0\], outside uint16 range.*no clipping"):
        write_image(tmp_path / "out.tif", image, dtype=np.uint16)
    with pytest.raises(ValueError, match="outside uint8 range"):
        write_image(tmp_path / "out.png", image[:1, :1] + 255.6, dtype=np.uint8)
    with pytest.raises(ValueError, match="overflow float32"):
        write_image(tmp_path / "out.tif", np.array([[1e300, 0.0]]), dtype=np.float32)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.tif"]
    write_image(tmp_path / "ok.tif", image[:, :1], dtype=np.uint16)
    np.testing.assert_array_equal(read_image(tmp_path / "ok.tif")[0], [[0], [65535]])


def _png_bytes():
    import io

    buffer = io.BytesIO()
    iio.imwrite(buffer, np.zeros((4, 4), np.uint8), extension=".png")
    return buffer.getvalue()


def _tiff_bytes():
    import io

    buffer = io.BytesIO()
    tifffile.imwrite(buffer, np.zeros((4, 4), np.uint16))
    return buffer.getvalue()


def _jpeg_bytes():
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(buffer, format="JPEG")
    return buffer.getvalue()


@pytest.mark.parametrize("name, content, message", [
    ("png-named.tif", _png_bytes, "cannot read image; it is a PNG file, not a TIFF as its .tif extension says; "
                                  "rename it to .png"),
    ("tiff-named.png", _tiff_bytes, "it is a TIFF file, not a PNG as its .png extension says; rename it to .tif"),
    ("jpeg-named.tiff", _jpeg_bytes, "it is a JPEG file, not a TIFF as its .tiff extension says.*gamma-encoded"),
    ("text.png", lambda: "width,height\n4,4\n".encode(), "it is a text file, not a PNG"),
    ("notes.dng", lambda: "exposure 0.3 s, ISO 100 — ünïcode\n".encode() * 20, "it is a text file, not a DNG"),
    ("png-named.dng", _png_bytes, "it is a PNG file, not a DNG camera raw file.*rename it to .png"),
    ("png-named.nef", _png_bytes, "it is a PNG file, not a NEF camera raw file"),
    ("empty.dng", lambda: b"", "corrupt, truncated or not a DNG camera raw file \\(the file is empty\\)"),
    ("empty.png", lambda: b"", "corrupt, truncated or not a PNG \\(the file is empty\\)"),
    ("tiff-named.dng", _tiff_bytes, "is a TIFF file without a DNGVersion tag, not a DNG.*rename it to .tif"),
])
def test_a_file_whose_extension_lies_is_named_for_what_it_is(tmp_path, name, content, message):
    (tmp_path / name).write_bytes(content())
    with pytest.raises(ValueError, match=message):
        read_image(tmp_path / name)


# ------------------------------------------------------------------------------------------------ DNG / raw

_CFA_INDEX = {"R": 0, "G": 1, "B": 2}


def write_dng(path, data, *, cfa="RGGB", black=64, white=4095, bits=16, compression=None, compressionargs=None,
              tile=None, active_area=None, preview=True, extratags=()):
    """A DNG as a camera or Adobe's converter writes one: an RGB preview in IFD 0 and the raw image in its SubIFD
    (``preview=False``: the raw in IFD 0). ``cfa`` is a Bayer pattern (``'RGGB'``), rows of a larger pattern
    (``'GGRGGB/...'``), None for a monochrome LinearRaw, or ``'rgb'`` for a 3-sample LinearRaw (``data`` M x N x 3).
    ``black`` is one level or, for a 2x2 cell, four (BlackLevelRepeatDim 2x2)."""
    dng = [(50706, "B", 4, (1, 4, 0, 0), True), (50707, "B", 4, (1, 1, 0, 0), True),
           (50708, "s", 0, "lensmotion test camera", True), (271, "s", 0, "lensmotion", True),
           (272, "s", 0, "test camera", True)]
    levels = np.atleast_1d(black)
    raw = [(50717, "H", 1, white, True), (50714, "H", len(levels), tuple(int(v) for v in levels), True)]
    if len(levels) == 4:
        raw.append((50713, "H", 2, (2, 2), True))
    if active_area is not None:
        raw.append((50829, "I", 4, active_area, True))
    raw += list(extratags)
    if cfa not in (None, "rgb"):
        rows = cfa.split("/") if "/" in cfa else [cfa[:2], cfa[2:]]
        raw += [(33421, "H", 2, (len(rows), len(rows[0])), True),
                (33422, "B", len(rows) * len(rows[0]), tuple(_CFA_INDEX[c] for c in "".join(rows)), True),
                (50710, "B", 3, (0, 1, 2), True), (50711, "H", 1, 1, True)]
    photometric = {None: "minisblack", "rgb": "rgb"}.get(cfa, 32803)
    options = dict(photometric=photometric, subfiletype=0, compression=compression, compressionargs=compressionargs,
                   tile=tile)
    if bits != 16:
        options["bitspersample"] = bits
    with tifffile.TiffWriter(path) as writer:
        if preview:
            writer.write(np.full((8, 12, 3), 128, np.uint8), photometric="rgb", subfiletype=1, subifds=1,
                         extratags=dng)
            writer.write(data, extratags=raw, **options)
        else:
            writer.write(data, extratags=dng + raw, **options)
    if cfa in (None, "rgb"):  # tifffile writes no LinearRaw photometric itself: set it in place
        with tifffile.TiffFile(path, mode="r+b") as tiff:
            page = tiff.pages[0].pages[0] if preview else tiff.pages[0]
            page.tags["PhotometricInterpretation"].overwrite(34892)


def sensor(shape, low=64, high=4095):
    data = RNG.integers(low, high + 1, shape, dtype=np.uint16)
    data.flat[:2] = low, high
    return data


@pytest.mark.parametrize("preview", [True, False])
@pytest.mark.parametrize("bits", [16, 12])
def test_a_monochrome_dng_is_the_image(tmp_path, rawpy, preview, bits):
    data = sensor((30, 44))
    write_dng(tmp_path / "mono.dng", data, cfa=None, bits=bits, preview=preview)
    image, metadata = read_image(tmp_path / "mono.dng")
    assert image.dtype == np.uint16 and metadata == {}
    np.testing.assert_array_equal(image, data)
    info = image_info(tmp_path / "mono.dng")
    assert (info.format, info.kind, info.black_level, info.white_level) == ("raw", "monochrome", 64, 4095)
    assert info.significant_bits == 12 and info.cfa_pattern is None
    assert not is_colour(tmp_path / "mono.dng")
    np.testing.assert_array_equal(read_image(tmp_path / "mono.dng", raw="mosaic")[0], data)
    with pytest.raises(ValueError, match="monochrome raw \\(no colour filter\\), so it has no green sites"):
        read_image(tmp_path / "mono.dng", raw="green")


def test_the_visible_area_of_a_dng_is_its_active_area(tmp_path, rawpy):
    data = sensor((40, 60))
    write_dng(tmp_path / "aa.dng", data, cfa=None, active_area=(4, 6, 36, 58))  # top, left, bottom, right
    np.testing.assert_array_equal(read_image(tmp_path / "aa.dng")[0], data[4:36, 6:58])


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_a_bayer_dng_is_refused_unless_asked_and_read_exactly_when_asked(tmp_path, rawpy, pattern):
    data = sensor((26, 34))
    write_dng(tmp_path / "bayer.dng", data, cfa=pattern, black=(60, 61, 62, 63))
    for colour in ("refuse", "luminance"):
        with pytest.raises(ValueError, match=f"colour mosaic \\({pattern} colour filter array\\).*raw='mosaic'.*"
                                             "raw='green'"):
            read_image(tmp_path / "bayer.dng", colour=colour)
    assert is_colour(tmp_path / "bayer.dng")
    mosaic, _ = read_image(tmp_path / "bayer.dng", raw="mosaic")
    assert mosaic.dtype == np.uint16
    np.testing.assert_array_equal(mosaic, data)
    info = image_info(tmp_path / "bayer.dng", raw="mosaic")
    assert (info.kind, info.cfa_pattern, info.white_level) == ("mosaic", pattern, 4095)
    assert info.cfa_black_levels == ((60, 61), (62, 63)) and info.black_level is None

    green, _ = read_image(tmp_path / "bayer.dng", raw="green")
    sites = [(i // 2, i % 2) for i, letter in enumerate(pattern) if letter == "G"]  # from the pattern written
    expected = np.rint(sum(data[r::2, c::2].astype(float) for r, c in sites) / 2)
    assert green.shape == (13, 17) and green.dtype == np.uint16
    np.testing.assert_array_equal(green, expected)
    green_info = image_info(tmp_path / "bayer.dng", raw="green")
    levels = {(0, 0): 60, (0, 1): 61, (1, 0): 62, (1, 1): 63}
    assert green_info.kind == "green" and green_info.black_level == np.mean([levels[s] for s in sites])


def test_green_of_an_odd_sized_mosaic_drops_the_last_row_and_column(tmp_path, rawpy):
    data = sensor((23, 31))
    write_dng(tmp_path / "odd.dng", data, cfa="RGGB", preview=False)
    green, _ = read_image(tmp_path / "odd.dng", raw="green")
    assert green.shape == (11, 15)
    np.testing.assert_array_equal(green, np.rint((data[0:22:2, 1:30:2].astype(float) + data[1:22:2, 0:30:2]) / 2))


@pytest.mark.parametrize("top, left", [(0, 0), (2, 2), (1, 0), (0, 1), (1, 1), (3, 2)])
def test_the_cfa_pattern_is_that_of_the_data_returned(tmp_path, rawpy, top, left):
    """DNG's CFAPattern starts at the ActiveArea's top-left pixel. LibRaw 0.22 moves an odd top or left edge one
    pixel in (to an even margin), so the mosaic may start a row or column later: the pattern reported must be the
    one of the pixel the returned data start at, whatever LibRaw does."""
    written = np.array([["R", "G"], ["G", "B"]])
    data = sensor((40, 50))
    write_dng(tmp_path / "aa.dng", data, cfa="RGGB", active_area=(top, left, 38, 47))
    mosaic, _ = read_image(tmp_path / "aa.dng", raw="mosaic")
    starts = [(r, c) for r in range(top, top + 2) for c in range(left, left + 2)
              if np.array_equal(mosaic, data[r:38, c:47])]
    assert len(starts) == 1, "the visible area is the active area, give or take LibRaw's even margin"
    row, col = starts[0]
    expected = np.roll(written, (top - row, left - col), axis=(0, 1))
    assert image_info(tmp_path / "aa.dng", raw="mosaic").cfa_pattern == "".join(expected.ravel())
    green, _ = read_image(tmp_path / "aa.dng", raw="green")
    sites = [(r, c) for r in range(2) for c in range(2) if expected[r, c] == "G"]
    rows, cols = mosaic.shape[0] // 2, mosaic.shape[1] // 2
    np.testing.assert_array_equal(green, np.rint(sum(mosaic[r::2, c::2][:rows, :cols].astype(float)
                                                     for r, c in sites) / 2))


def test_a_dng_linearisation_table_is_applied(tmp_path, rawpy):
    """LibRaw returns linear values: a DNG LinearizationTable (here 8-bit codes -> 12-bit values) is applied."""
    codes = RNG.integers(0, 256, (24, 30), dtype=np.uint16)
    table = np.round((np.arange(256) / 255) ** 2 * 4095).astype(np.uint16)
    write_dng(tmp_path / "curve.dng", codes, cfa=None, black=0,
              extratags=[(50712, "H", 256, tuple(int(v) for v in table), True)])
    np.testing.assert_array_equal(read_image(tmp_path / "curve.dng")[0], table[codes])


def test_a_lossless_jpeg_tiled_dng_is_read_exactly(tmp_path, rawpy):
    data = sensor((64, 96))
    write_dng(tmp_path / "ljpeg.dng", data, compression="jpeg", tile=(32, 32),
              compressionargs={"lossless": True, "bitspersample": 12})
    with tifffile.TiffFile(tmp_path / "ljpeg.dng") as tiff:
        assert tiff.pages[0].pages[0].compression == 7
    np.testing.assert_array_equal(read_image(tmp_path / "ljpeg.dng", raw="mosaic")[0], data)


def test_a_non_bayer_mosaic_is_read_as_mosaic_only(tmp_path, rawpy):
    xtrans = "GGRGGB/GGBGGR/BRGRBG/GGBGGR/GGRGGB/RBGBRG"
    data = sensor((24, 36))
    write_dng(tmp_path / "xtrans.dng", data, cfa=xtrans, black=10)
    np.testing.assert_array_equal(read_image(tmp_path / "xtrans.dng", raw="mosaic")[0], data)
    info = image_info(tmp_path / "xtrans.dng", raw="mosaic")
    assert info.cfa_pattern == xtrans and info.black_level == 10
    with pytest.raises(ValueError, match="raw='green' needs a 2x2 Bayer filter.*repeats as GGRGGB/"):
        read_image(tmp_path / "xtrans.dng", raw="green")


def test_a_linear_rgb_dng_is_colour(tmp_path, rawpy):
    rgb = sensor((24, 32, 3))
    write_dng(tmp_path / "linear.dng", rgb, cfa="rgb")
    with pytest.raises(ValueError, match="linear \\(already demosaiced\\) colour raw.*colour='luminance'"):
        read_image(tmp_path / "linear.dng")
    assert is_colour(tmp_path / "linear.dng")
    luminance, _ = read_image(tmp_path / "linear.dng", colour="luminance")
    expected = np.rint(np.tensordot(rgb.astype(float), image_io.LUMINANCE_WEIGHTS, axes=([-1], [0])))
    np.testing.assert_array_equal(luminance, expected)
    assert image_info(tmp_path / "linear.dng", colour="luminance").black_level == pytest.approx(64)


def test_dng_values_above_the_white_level_are_refused(tmp_path, rawpy):
    data = sensor((24, 24), high=4095)
    data[5, 5] = 4100
    write_dng(tmp_path / "hot.dng", data, cfa=None, white=4095)
    with pytest.raises(ValueError, match="raw values up to 4100 but its WhiteLevel is 4095"):
        read_image(tmp_path / "hot.dng")


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9, 0.995])
def test_a_truncated_dng_gives_a_clear_error_and_nothing_on_stderr(tmp_path, rawpy, fraction, capfd):
    write_dng(tmp_path / "good.dng", sensor((64, 64)), cfa=None)
    content = (tmp_path / "good.dng").read_bytes()
    (tmp_path / "bad.dng").write_bytes(content[:int(len(content) * fraction)])
    with pytest.raises(ValueError, match="cannot read image; the file is corrupt, truncated or not a.*"
                                         "LibRaw: .*(Unexpected end of file|Input/output error)"):
        read_image(tmp_path / "bad.dng")
    assert capfd.readouterr().err == ""


def test_what_libraw_cannot_read_is_named(tmp_path, rawpy):
    (tmp_path / "noise.nef").write_bytes(bytes(RNG.integers(0, 256, 4000, dtype=np.uint8)))
    with pytest.raises(ValueError, match="not a raw format LibRaw [0-9.]+ reads \\(LibRaw: Unsupported file format"):
        read_image(tmp_path / "noise.nef")
    (tmp_path / "notes.cr2").write_text("shot list\n", encoding="utf-8")
    with pytest.raises(ValueError, match="it is a text file, not a CR2 camera raw file"):
        read_image(tmp_path / "notes.cr2")


def test_a_dng_named_tif_is_recognised(tmp_path, rawpy):
    write_dng(tmp_path / "frame.tif", sensor((8, 8)), cfa=None)
    with pytest.raises(ValueError, match="is a DNG camera raw file.*name it .dng"):
        read_image(tmp_path / "frame.tif", colour="luminance")


def test_raw_files_are_read_not_written_and_keep_a_sidecar(tmp_path, rawpy):
    data = sensor((24, 26))
    write_dng(tmp_path / "frame.dng", data, cfa=None)
    (tmp_path / "frame.dng.json").write_text('{"exposure_s": 0.3}', encoding="utf-8")
    image, metadata = read_image(tmp_path / "frame.dng")
    assert metadata == {"exposure_s": 0.3}
    with pytest.raises(ValueError, match="reads camera raw files \\(.dng\\) but does not write them"):
        write_image(tmp_path / "out.dng", image)
    with pytest.raises(ValueError, match="does not write them"):
        image_io.check_format(tmp_path / "out.nef", np.uint16)
    with pytest.raises(ValueError, match="raw must be one of"):
        read_image(tmp_path / "frame.dng", raw="demosaic")


def test_without_rawpy_a_raw_file_names_the_package(tmp_path):
    import subprocess
    import sys

    write_dng(tmp_path / "frame.dng", sensor((24, 24)), cfa=None)
    script = ("import sys; sys.modules['rawpy'] = None\n"
              "from lensmotion.image_io import read_image\n"
              f"read_image({str(tmp_path / 'frame.dng')!r})")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode != 0
    assert "reading camera raw files needs the rawpy package (LibRaw; pip install rawpy)" in result.stderr


def test_the_commands_read_a_bayer_dng_only_as_asked_and_say_how(tmp_path, rawpy, capsys):
    from lensmotion.cli import main

    data = sensor((64, 96))
    write_dng(tmp_path / "frame.dng", data)
    argv = ["deblur", str(tmp_path / "frame.dng"), "--psf-length", "5", "--iterations", "2",
            "--out", str(tmp_path / "out.tif")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "mosaic" in err and "--raw" in err and not (tmp_path / "out.tif").exists()
    assert main([*argv, "--raw", "green"]) == 0
    err = capsys.readouterr().err
    assert "note:" in err and "two green sites" in err and "RGGB" in err
    out, _ = image_io.read_image(tmp_path / "out.tif")
    assert out.shape == (32, 48)
