"""Tests of lensmotion.image_io: exact round trips, sidecar metadata, atomic writes and clear errors."""

import json

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

from lensmotion import image_io
from lensmotion.image_io import read_image, sidecar_path, write_image


def ramp(dtype, shape=(37, 53)):
    """Values covering the dtype's whole range (integers) or awkward floats."""
    count = int(np.prod(shape))
    if np.dtype(dtype).kind == "u":
        top = np.iinfo(dtype).max
        return (np.arange(count) * (top / (count - 1))).round().astype(dtype).reshape(shape)
    rng = np.random.default_rng(0)
    return (rng.standard_normal(shape) * 1e3).astype(dtype)


@pytest.mark.parametrize("suffix, dtype", [(".png", np.uint8), (".png", np.uint16), (".tif", np.uint8),
                                           (".tif", np.uint16), (".tiff", np.float32), (".tif", np.float64)])
def test_round_trip_is_exact(tmp_path, suffix, dtype):
    image = ramp(dtype)
    path = tmp_path / f"frame{suffix}"
    write_image(path, image)
    back, metadata = read_image(path)
    assert back.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(back, image)
    assert metadata == {}


def test_files_are_readable_by_other_libraries(tmp_path):
    image = ramp(np.uint16)
    write_image(tmp_path / "a.png", image)
    write_image(tmp_path / "a.tif", image.astype(np.float32))
    np.testing.assert_array_equal(iio.imread(tmp_path / "a.png"), image)
    np.testing.assert_array_equal(tifffile.imread(tmp_path / "a.tif"), image.astype(np.float32))


def test_tiff_stack_round_trip(tmp_path):
    stack = np.stack([ramp(np.float32), ramp(np.float32) + 1])
    write_image(tmp_path / "stack.tif", stack)
    np.testing.assert_array_equal(read_image(tmp_path / "stack.tif")[0], stack)


def test_metadata_round_trip(tmp_path):
    metadata = {"capture": {"exposure_s": np.float64(0.3), "displacement_positions": 1000, "segments": 20},
                "psf": {"taps": np.arange(3, dtype=np.float32), "length_px": np.int64(178)}, "note": "ü"}
    path = tmp_path / "capture.tif"
    write_image(path, ramp(np.uint16), metadata=metadata)
    assert sidecar_path(path).name == "capture.tif.json"
    _, back = read_image(path)
    assert back == {"capture": {"exposure_s": 0.3, "displacement_positions": 1000, "segments": 20},
                    "psf": {"taps": [0.0, 1.0, 2.0], "length_px": 178}, "note": "ü"}


def test_conversion_only_when_asked_and_never_clipped(tmp_path):
    image = np.array([[0.4, 1.6], [255.0, 65535.2]])
    with pytest.raises(ValueError, match="cannot store float64.*dtype='uint16'"):
        write_image(tmp_path / "a.png", image)
    write_image(tmp_path / "a.png", image, dtype=np.uint16)
    np.testing.assert_array_equal(read_image(tmp_path / "a.png")[0], [[0, 2], [255, 65535]])
    with pytest.raises(ValueError, match="outside uint8 range"):
        write_image(tmp_path / "b.png", image, dtype=np.uint8)
    assert not (tmp_path / "b.png").exists()


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "result.tif"
    old = ramp(np.float32)
    write_image(path, old, metadata={"version": 1})
    real_imwrite = tifffile.imwrite

    def half_then_fail(target, data, **kwargs):
        real_imwrite(target, data[: data.shape[0] // 2], **kwargs)
        raise OSError("disk full")

    monkeypatch.setattr(tifffile, "imwrite", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        write_image(path, old + 1, metadata={"version": 2})
    image, metadata = read_image(path)
    np.testing.assert_array_equal(image, old)
    assert metadata == {"version": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.tif", "result.tif.json"]


@pytest.mark.parametrize("suffix", [".png", ".tif"])
@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.5, 0.99])
def test_truncated_files_give_clear_errors(tmp_path, suffix, fraction):
    path = tmp_path / f"good{suffix}"
    write_image(path, ramp(np.uint16, (64, 64)))
    content = path.read_bytes()
    bad = tmp_path / f"bad{suffix}"
    bad.write_bytes(content[: int(len(content) * fraction)])
    with pytest.raises(ValueError, match="corrupt, truncated"):
        read_image(bad)


def test_garbage_and_bad_sidecar_give_clear_errors(tmp_path):
    (tmp_path / "noise.tif").write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 200, np.uint8)))
    with pytest.raises(ValueError, match="corrupt"):
        read_image(tmp_path / "noise.tif")
    (tmp_path / "text.tif").write_bytes(b"not a tiff at all" * 10)
    with pytest.raises(ValueError, match="cannot read image; it is a text file, not a TIFF"):
        read_image(tmp_path / "text.tif")
    write_image(tmp_path / "ok.tif", ramp(np.uint8))
    sidecar_path(tmp_path / "ok.tif").write_text("{broken", encoding="utf-8")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_image(tmp_path / "ok.tif")


def test_colour_is_refused_or_converted_to_luminance(tmp_path):
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 100, 200, 50
    iio.imwrite(tmp_path / "c.png", rgb)
    tifffile.imwrite(tmp_path / "c.tif", rgb, photometric="rgb")
    for name in ("c.png", "c.tif"):
        with pytest.raises(ValueError, match="colour image"):
            read_image(tmp_path / name)
        grey, _ = read_image(tmp_path / name, colour="luminance")
        assert grey.dtype == np.uint8, "luminance keeps the file's scale, as a greyscale file of that dtype"
        np.testing.assert_array_equal(grey, round(0.2126 * 100 + 0.7152 * 200 + 0.0722 * 50))
        assert image_io.is_colour(tmp_path / name)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_colour_files_scale_like_greyscale_files(tmp_path, dtype):
    from lensmotion.scenes import image_to_radiance

    grey = ramp(dtype)
    suffix = ".png" if dtype == np.uint8 else ".tif"
    write = iio.imwrite if suffix == ".png" else lambda path, data: tifffile.imwrite(path, data, photometric="rgb")
    write(tmp_path / f"rgb{suffix}", np.stack([grey] * 3, axis=-1))
    write(tmp_path / f"rgba{suffix}", np.stack([grey] * 3 + [np.full_like(grey, 7)], axis=-1))
    write_image(tmp_path / f"grey{suffix}", grey)
    expected = image_to_radiance(read_image(tmp_path / f"grey{suffix}")[0])
    assert not image_io.is_colour(tmp_path / f"grey{suffix}")
    for name in (f"rgb{suffix}", f"rgba{suffix}"):
        luminance, _ = read_image(tmp_path / name, colour="luminance")
        np.testing.assert_array_equal(image_to_radiance(luminance), expected)


def test_palette_files_are_converted_through_their_colour_map(tmp_path):
    from PIL import Image

    rgb = np.zeros((5, 8, 3), np.uint8)
    rgb[:, :4] = (255, 0, 0)
    rgb[:, 4:] = (0, 0, 255)
    for name in ("p.png", "p.tif"):
        Image.fromarray(rgb).convert("P").save(tmp_path / name)
        luminance, _ = read_image(tmp_path / name, colour="luminance")
        top = np.iinfo(luminance.dtype).max
        np.testing.assert_allclose(luminance[:, :4] / top, 0.2126, atol=1 / 255)
        np.testing.assert_allclose(luminance[:, 4:] / top, 0.0722, atol=1 / 255)


@pytest.mark.parametrize("compression", ["tiff_lzw", "tiff_adobe_deflate", "packbits", "jpeg"])
def test_compressed_tiffs_from_other_software_open(tmp_path, compression):
    from PIL import Image

    grey = ramp(np.uint8, (48, 64))
    Image.fromarray(grey).save(tmp_path / "g.tif", compression=compression)
    back, _ = read_image(tmp_path / "g.tif")
    if compression == "jpeg":
        assert np.abs(back.astype(int) - grey).mean() < 3, "lossy, but the same picture"
    else:
        np.testing.assert_array_equal(back, grey)


def test_a_missing_codec_is_named(tmp_path):
    import subprocess
    import sys

    from PIL import Image

    Image.fromarray(ramp(np.uint8)).save(tmp_path / "g.tif", compression="tiff_lzw")
    script = ("import sys; sys.modules['imagecodecs'] = None\n"
              "from lensmotion.image_io import read_image\n"
              f"read_image({str(tmp_path / 'g.tif')!r})")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode != 0
    assert "compressed with LZW, which needs the imagecodecs package" in result.stderr


def test_a_folder_is_not_reported_as_missing(tmp_path):
    (tmp_path / "d.tif").mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder, not an image file"):
        read_image(tmp_path / "d.tif")
    with pytest.raises(IsADirectoryError, match="is a folder"):
        read_image(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such image file"):
        read_image(tmp_path / "missing.tif")


def test_the_sidecar_can_be_skipped(tmp_path):
    write_image(tmp_path / "ok.tif", ramp(np.uint8))
    sidecar_path(tmp_path / "ok.tif").write_text("{broken", encoding="utf-8")
    image, metadata = read_image(tmp_path / "ok.tif", sidecar="ignore")
    assert metadata == {} and image.shape == (37, 53)


@pytest.mark.parametrize("image, path, message", [
    (np.ones((4, 4)), "a.jpg", "unknown image extension"),
    (np.ones((4, 4), np.float32), "a.png", "PNG cannot store float32"),
    (np.full((4, 4), np.nan, np.float32), "a.tif", "NaN or infinite"),
    (np.ones((4, 4, 3), np.uint8), "a.png", "one monochrome plane"),
    (np.ones((4, 4), complex), "a.tif", "unsupported image dtype"),
    (np.ones(4, np.uint8), "a.tif", "monochrome"),
])
def test_bad_writes_are_refused(tmp_path, image, path, message):
    with pytest.raises(ValueError, match=message):
        write_image(tmp_path / path, image)
    assert list(tmp_path.iterdir()) == []


def test_unserialisable_metadata_is_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match="metadata cannot be written"):
        write_image(tmp_path / "a.tif", ramp(np.uint8), metadata={"bad": object()})
    with pytest.raises(ValueError, match="metadata cannot be written"):
        write_image(tmp_path / "a.tif", ramp(np.uint8), metadata={"bad": float("nan")})
    assert list(tmp_path.iterdir()) == []


def test_reading_refuses_nan_and_missing_files(tmp_path):
    tifffile.imwrite(tmp_path / "nan.tif", np.full((3, 3), np.inf, np.float32))
    with pytest.raises(ValueError, match="NaN or infinite"):
        read_image(tmp_path / "nan.tif")
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.tif")
    with pytest.raises(ValueError, match="unknown image extension"):
        read_image(tmp_path / "x.bmp")


def test_sidecar_is_valid_json_on_disk(tmp_path):
    write_image(tmp_path / "a.tif", ramp(np.uint8), metadata={"k": 1})
    assert json.loads(sidecar_path(tmp_path / "a.tif").read_text()) == {"k": 1}
    assert image_io.FORMAT_DTYPES[".png"] == (np.dtype(np.uint8), np.dtype(np.uint16))


def test_planar_rgb_tiffs_are_read_channel_by_channel(tmp_path):
    planes = np.stack([np.full((4, 5), value, np.uint16) for value in (10, 20, 30)])
    tifffile.imwrite(tmp_path / "sep.tif", planes, photometric="rgb", planarconfig="separate")
    luminance, _ = read_image(tmp_path / "sep.tif", colour="luminance")
    assert luminance.shape == (4, 5)
    np.testing.assert_array_equal(luminance, round(0.2126 * 10 + 0.7152 * 20 + 0.0722 * 30))


def test_tifffile_complaints_do_not_leak_onto_stderr(tmp_path, capfd):
    with open(tmp_path / "empty.tif", "wb") as handle:
        handle.write(b"II*\x00\x00\x00\x00\x00")
    with pytest.raises(ValueError, match="corrupt, truncated or not a TIF"):
        read_image(tmp_path / "empty.tif")
    assert capfd.readouterr().err == ""


# --- hostile files: a pixel limit read from the header, and every decoder failure a clear ValueError --------------


def _patched_tiff(tmp_path, values, counts=None, name="patched.tif"):
    """A valid 8x8 uint16 TIFF written by tifffile, then tag values (and counts) overwritten in place."""
    import struct

    path = tmp_path / name
    tifffile.imwrite(path, ramp(np.uint16, (8, 8)), photometric="minisblack")
    content = bytearray(path.read_bytes())
    with tifffile.TiffFile(path) as tiff:
        tags = {code: (tiff.pages[0].tags[code].valueoffset, int(tiff.pages[0].tags[code].dtype))
                for code in set(values) | set(counts or {})}
    for code, count in (counts or {}).items():
        offset = tags[code][0] - 4
        content[offset:offset + 4] = struct.pack("<I", count)
    for code, value in values.items():
        offset, datatype = tags[code]
        form = {3: "<H", 4: "<I"}[datatype]
        content[offset:offset + struct.calcsize(form)] = struct.pack(form, value)
    path.write_bytes(bytes(content))
    return path


@pytest.fixture(scope="module")
def bomb_png(tmp_path_factory):
    """A valid 14000x14000 black 1-bit PNG: 24 KB on disk, 196 million pixels."""
    from PIL import Image

    path = tmp_path_factory.mktemp("bomb") / "bomb.png"
    Image.new("1", (14000, 14000)).save(path)
    return path


def test_the_pixel_limit_allows_the_sensor_and_well_beyond():
    assert image_io.MAX_PIXELS >= 8 * 4872 * 3248


def test_a_tiff_header_asking_for_416_gib_is_refused_before_decoding(tmp_path):
    path = _patched_tiff(tmp_path, {256: 473_000, 257: 473_000})
    with pytest.raises(ValueError, match=r"patched\.tif: the image is 473000x473000 \(223,729,000,000 pixels\), more "
                                         r"than the 134,217,728 pixels"):
        read_image(path)
    with pytest.raises(ValueError, match="223,729,000,000 pixels"):
        image_io.image_info(path)


def test_a_png_decompression_bomb_is_refused_before_decoding(bomb_png):
    assert bomb_png.stat().st_size < 200_000
    for function in (read_image, image_io.is_colour, image_io.image_info):
        with pytest.raises(ValueError, match=r"bomb\.png: the image is 14000x14000 \(196,000,000 pixels\), more than "
                                             "the 134,217,728 pixels"):
            function(bomb_png)


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_max_pixels_raises_or_lowers_the_limit(tmp_path, suffix):
    path = tmp_path / f"small{suffix}"
    write_image(path, ramp(np.uint16, (20, 30)))
    with pytest.raises(ValueError, match=r"20x30 \(600 pixels\), more than the 599 pixels"):
        read_image(path, max_pixels=599)
    with pytest.raises(ValueError, match="more than the 599 pixels"):
        image_io.image_info(path, max_pixels=599)
    assert read_image(path, max_pixels=600)[0].shape == (20, 30)
    assert image_io.image_info(path, max_pixels=600).shape == (20, 30)


def test_a_tiff_stack_counts_every_page(tmp_path):
    path = tmp_path / "stack.tif"
    write_image(path, np.zeros((3, 10, 10), np.float32))
    with pytest.raises(ValueError, match=r"the image is 3x10x10 \(300 pixels\), more than the 299 pixels"):
        read_image(path, max_pixels=299)
    assert read_image(path, max_pixels=300)[0].shape == (3, 10, 10)


def test_pillow_warns_about_nothing_lensmotion_allows(tmp_path, monkeypatch):
    from PIL import Image

    path = tmp_path / "small.png"
    write_image(path, ramp(np.uint8, (20, 30)))
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 400)
    assert read_image(path)[0].shape == (20, 30), "Pillow's DecompressionBombWarning is not an error"
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)
    for function in (read_image, image_io.is_colour):
        with pytest.raises(ValueError, match=r"small\.png: cannot read image; Pillow refuses images of more than 200 "
                                             r"pixels \(PIL\.Image\.MAX_IMAGE_PIXELS"):
            function(path)


@pytest.mark.parametrize("values, counts, cause, functions", [
    ({256: 0}, None, "ZeroDivisionError", (read_image, image_io.image_info)),
    ({257: 8}, {257: 2}, "TypeError", (read_image, image_io.image_info, image_io.is_colour)),
])
def test_tiff_decoder_failures_are_corrupt_file_errors(tmp_path, values, counts, cause, functions):
    path = _patched_tiff(tmp_path, values, counts)
    for function in functions:
        with pytest.raises(ValueError, match=rf"patched\.tif: cannot read image; the file is corrupt, truncated or "
                                             rf"not a TIFF \({cause}: "):
            function(path)


@pytest.mark.parametrize("suffix", [".tif", ".png"])
@pytest.mark.parametrize("error", [MemoryError("Unable to allocate 417. GiB"), AssertionError("dtype is None"),
                                   ZeroDivisionError("integer division or modulo by zero")])
def test_whatever_a_decoder_raises_is_a_corrupt_file_error(tmp_path, monkeypatch, suffix, error):
    import imageio.v3

    path = tmp_path / f"ok{suffix}"
    write_image(path, ramp(np.uint16))

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(tifffile.TiffFile, "asarray", fail)
    monkeypatch.setattr(imageio.v3, "imread", fail)
    what = "a PNG" if suffix == ".png" else "a TIFF"
    with pytest.raises(ValueError, match=rf"ok\{suffix}: cannot read image; the file is corrupt, truncated or not "
                                         rf"{what} \({type(error).__name__}: {error}\)"):
        read_image(path)


def test_a_broken_tiff_named_dng_is_a_corrupt_file_error(tmp_path):
    path = _patched_tiff(tmp_path, {257: 8}, {257: 2}, name="patched.dng")
    with pytest.raises(ValueError, match=r"patched\.dng: cannot read image; the file is corrupt, truncated or not a "
                                         r"DNG \(TypeError: "):
        read_image(path)
