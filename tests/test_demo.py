"""Tests of the main job: the whole chain on a small built-in scene, its numbers and its files."""

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from lensmotion import firmware
from lensmotion.cli import main
from lensmotion.demo import DemoConfig, psnr_db, run_demo

SMALL = dict(shape=(360, 720), exposure_s=0.3, displacement_positions=250.0, n_segments=14,
             head_velocity_m_per_s=0.1, iterations=25)

try:
    firmware.load_library()
    NATIVE = True
except firmware.FirmwareUnavailableError:
    NATIVE = False


@pytest.fixture(scope="module")
def ideal_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-ideal")
    return out, run_demo(out, DemoConfig(path_source="ideal", **SMALL), progress=False)


def test_calibration_recovers_the_psf_of_the_path(ideal_run):
    _, summary = ideal_run
    assert summary["designed_psf_length_px"] == pytest.approx(0.178 * 250)
    assert abs(summary["fitted_psf_length_px"] - summary["true_psf_length_px"]) <= 2
    assert summary["fitted_shift_px"][0] == pytest.approx(summary["true_shift_px"][0], abs=0.5)
    assert summary["calibration_r_squared"] > 0.98


def test_deblurring_raises_psnr_on_the_static_region(ideal_run):
    _, summary = ideal_run
    assert summary["head_inside_invariance_range"]
    assert summary["psnr_deblurred_db"] > summary["psnr_capture_db"] + 3.0
    assert summary["psnr_static_deblurred_db"] > summary["psnr_static_capture_db"] + 3.0


def test_outputs_are_written_and_the_report_links_resolve(ideal_run):
    out, summary = ideal_run
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("true_psf_length_px", "fitted_psf_length_px", "fitted_shift_px", "psnr_capture_db",
                "psnr_deblurred_db"):
        assert on_disk[key] == summary[key]
    report = (out / "report.html").read_text()
    links = re.findall(r'(?:src|href)="([^"]+)"', report)
    assert len(links) >= 10
    for link in links:
        if link.startswith("#"):
            assert f'id="{link[1:]}"' in report, link
        else:
            assert "/" not in link and (out / link).is_file(), link
    capture_sidecar = json.loads((out / "moving-motion-invariant.tif.json").read_text())
    assert capture_sidecar["demo"]["displacement_positions"] == 250.0


def test_to_radiance_inverts_the_noiseless_sensor():
    from lensmotion import capture, designers, scenes

    scene = scenes.bar_scene((64, 256))
    result = capture.capture_program(scene, designers.hold(0.3), noise=False)
    radiance = result.to_radiance()
    gain = result.metadata["sensor"]["gain_e_per_dn"]
    step = gain / (result.metadata["sensor"]["quantum_efficiency"] * result.photons_per_unit)
    assert np.max(np.abs(radiance - result.irradiance)) <= step


def test_psnr_matches_scikit_image_and_refuses_an_empty_region(rng):
    from skimage.metrics import peak_signal_noise_ratio

    truth = rng.uniform(0, 1, (32, 32))
    estimate = truth + rng.normal(0, 0.05, truth.shape)
    mask = np.ones(truth.shape, dtype=bool)
    assert psnr_db(estimate, truth, mask) == pytest.approx(peak_signal_noise_ratio(truth, estimate, data_range=1.0))
    with pytest.raises(ValueError, match="empty"):
        psnr_db(estimate, truth, np.zeros_like(mask))


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="path_source"):
        DemoConfig(path_source="magic")
    with pytest.raises(ValueError, match="shape"):
        DemoConfig(shape=(10, 10))


@pytest.mark.native
@pytest.mark.skipif(not NATIVE, reason="the firmware host library is not built (run `make install`)")
def test_cli_demo_with_the_firmware_in_the_loop(tmp_path, capsys):
    status = main(["demo", "--out", str(tmp_path), "--shape", "360,720", "--displacement", "250", "--segments", "14",
                   "--head-velocity-m-per-s", "0.1", "--iterations", "20", "--quiet", "--json"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["config"]["path_source"] == "hil"
    assert summary["lens_simulation"]["completed"] and summary["lens_simulation"]["faults"] == []
    assert abs(summary["fitted_psf_length_px"] - summary["true_psf_length_px"]) <= 3
    assert summary["psnr_deblurred_db"] > summary["psnr_capture_db"]
    assert Path(tmp_path, "lens-simulation.png").is_file()


def test_a_frame_too_small_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(ValueError, match="leaves no static background"):
        run_demo(out, DemoConfig(path_source="ideal", shape=(200, 400)), progress=False)
    assert not out.exists()
    existing = tmp_path / "file.json"
    existing.write_text("{}")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        run_demo(existing, DemoConfig(path_source="ideal", **SMALL), progress=False)
    assert existing.read_text() == "{}"


class _Page(HTMLParser):
    """The parts of report.html the tests look at: images, glossary terms, visible text."""

    def __init__(self):
        super().__init__()
        self.images, self.terms, self.text, self.meta = [], [], [], []
        self._skip = 0
        self._in_term = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs)
        elif tag == "meta":
            self.meta.append(attrs)
        elif tag in ("style", "script"):
            self._skip += 1
        elif tag == "dt":
            self._in_term = True
            self.terms.append("")

    def handle_endtag(self, tag):
        if tag in ("style", "script"):
            self._skip -= 1
        elif tag == "dt":
            self._in_term = False

    def handle_data(self, data):
        if self._in_term:
            self.terms[-1] += data
        if not self._skip:
            self.text.append(data)


def _page(out):
    page = _Page()
    page.feed((out / "report.html").read_text())
    return page


def test_report_images_have_alt_text_and_their_true_size_and_the_page_is_responsive(ideal_run):
    import imageio.v3 as iio

    out, _ = ideal_run
    page = _page(out)
    assert any(meta.get("name") == "viewport" for meta in page.meta), "no viewport: phones zoom out to desktop width"
    assert len(page.images) >= 20
    for image in page.images:
        assert image.get("alt", "").strip(), f"{image['src']} has no alt text"
        rows, cols = iio.imread(out / image["src"]).shape[:2]
        assert (int(image["width"]), int(image["height"])) == (cols, rows), f"{image['src']}: wrong intrinsic size"
    style = (out / "report.html").read_text().split("<style>")[1].split("</style>")[0]
    assert "display:grid" in style and "48%" not in style and "inline-block" not in style
    for tif in out.glob("*.tif"):
        assert f'href="{tif.name}"' in (out / "report.html").read_text(), f"{tif.name} is not linked"


def test_zoomed_crops_are_pixel_exact_enlargements_that_show_the_gain(ideal_run):
    import imageio.v3 as iio

    out, summary = ideal_run
    report = (out / "report.html").read_text()
    assert set(summary["crops"]) == {"head", "bar"}
    for region in summary["crops"].values():
        (top, bottom), (left, right), factor = region["rows"], region["cols"], region["upscale_factor"]
        assert factor >= 2 and bottom - top >= 24 and right - left >= 24
        quality = {}
        for crop in region["crops"]:
            assert f'src="{crop["file"]}"' in report
            zoomed = iio.imread(out / crop["file"])
            assert zoomed.shape == ((bottom - top) * factor, (right - left) * factor)
            pixels = zoomed[::factor, ::factor]
            np.testing.assert_array_equal(zoomed, np.repeat(np.repeat(pixels, factor, 0), factor, 1))
            sidecar = json.loads((out / (crop["file"] + ".json")).read_text())
            assert sidecar["crop"]["rows"] == [top, bottom] and sidecar["crop"]["upscale_factor"] == factor
            if crop["image"] != "reference":
                frame = iio.imread(out / f"{crop['image']}.png")
                np.testing.assert_array_equal(pixels, frame[top:bottom, left:right])
                quality[crop["image"]] = crop["psnr_db"]
        assert quality["moving-motion-invariant-deblurred"] > quality["moving-motion-invariant"] + 2.0
    bar = summary["crops"]["bar"]
    reference = iio.imread(out / "crop-bar-reference.png")[::bar["upscale_factor"], ::bar["upscale_factor"]]
    sharp = iio.imread(out / "sharp-scene.png")
    np.testing.assert_array_equal(reference, sharp[bar["rows"][0]:bar["rows"][1], bar["cols"][0]:bar["cols"][1]])


def test_the_head_crop_follows_the_head_to_where_deblurring_puts_it(ideal_run):
    from lensmotion import image_io, scenes

    out, summary = ideal_run
    shape = tuple(summary["config"]["shape"])
    deblurred, _ = image_io.read_image(out / "moving-motion-invariant-deblurred.tif")
    head = scenes.head_scene(shape, velocity_px_per_s=(0.0, 0.0))
    rows, cols = head.metadata["head_size_rc"]
    centre_r, centre_c = head.metadata["head_centre_rc"]

    def psnr_at(shift_px):
        moved = scenes.head_scene(shape, velocity_px_per_s=(0.0, 0.0), head_centre_rc=(centre_r, centre_c + shift_px))
        mask = np.zeros(shape, dtype=bool)
        mask[int(centre_r - 0.3 * rows):int(centre_r + 0.3 * rows),
             int(centre_c + shift_px - 0.3 * cols):int(centre_c + shift_px + 0.3 * cols)] = True
        return psnr_db(deblurred, moved.composite(), mask)

    shift = summary["head_shift_in_deblurred_px"]
    assert shift > 5, "the head has moved on from where the exposure started"
    assert psnr_at(shift) > max(psnr_at(0), psnr_at(2 * shift)) + 2.0


def test_the_report_speaks_plainly_and_explains_its_terms(ideal_run):
    out, _ = ideal_run
    page = _page(out)
    text = " ".join(" ".join(page.text).split())
    assert not re.search(r"\bhil\b", text, flags=re.IGNORECASE), "the path source's code name leaks into the page"
    assert "g d" not in text and "Lens path: " not in text
    terms = " | ".join(page.terms)
    for term in ("PSF", "PSNR", "MTF", "N", "d, lens position", "Ns", "vmax", "L1", "Richardson-Lucy",
                 "Firmware in the loop"):
        assert term in terms, f"{term} is used but not explained"
    assert "dB" in text and "higher is better" in text


def test_every_png_sidecar_says_what_the_image_is_and_how_it_was_made(ideal_run):
    from lensmotion import image_io, plots

    out, _ = ideal_run
    sidecars = sorted(out.glob("*.png.json"))
    assert len(sidecars) == 7 + 8, "seven previews and eight crops"
    for sidecar in sidecars:
        content = json.loads(sidecar.read_text())
        assert content["demo"]["displacement_positions"] == 250.0, sidecar.name
        assert ("preview" in content) != ("crop" in content), sidecar.name
    for name in ("sharp-scene", "moving-motion-invariant-deblurred"):
        preview = json.loads((out / f"{name}.png.json").read_text())["preview"]
        assert preview["of"] == f"{name}.tif" and (out / preview["of"]).is_file()
        data, _ = image_io.read_image(out / preview["of"])
        shown, _ = image_io.read_image(out / f"{name}.png")
        remade = plots.display_image(data, white=preview["display"]["white_radiance"],
                                     gamma=preview["display"]["gamma"])
        np.testing.assert_array_equal(shown, remade)
