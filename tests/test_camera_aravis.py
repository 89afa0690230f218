"""The Aravis camera backend against Aravis's own GigE Vision simulator, ``arv-fake-gv-camera-0.8``, on loopback.

The simulator (Debian ``aravis-tools``) is started for this module and stopped after it. Its frames are a
diagonal ramp: at exposure 10 ms and gain 0 the pixel at (row, col) is ``(col + row + frame id) mod 255`` in
``Mono8`` and ``mod 65535`` in ``Mono16``. Without the simulator, PyGObject or the Aravis typelib the tests that
need them skip and say what to install (``scripts/install-camera.sh``; ``pip install "pygobject<3.51"``).
"""

import gc
import json
import shutil
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from lensmotion import camera_aravis
from lensmotion.camera import PIXEL_FORMATS, CameraError, CameraSettings, open_camera
from lensmotion.camera_aravis import AravisCamera

FAKE_CAMERA = "arv-fake-gv-camera-0.8"
FAKE_ID = "Aravis-Fake-GV01"
#: The simulator's ramp wraps at these values (the exposure and gain of RAMP_S leave it unscaled).
RAMP_MODULUS = {"Mono8": 255, "Mono16": 65535}
RAMP_S = 0.01
START_TIMEOUT_S = 15.0


@pytest.fixture(scope="module")
def fake_camera(tmp_path_factory):
    """Aravis's GigE Vision simulator on the loopback interface, seen by Aravis; stopped at the end."""
    executable = shutil.which(FAKE_CAMERA)
    if executable is None:
        pytest.skip(f"{FAKE_CAMERA} not found (Debian package aravis-tools; scripts/install-camera.sh installs it)")
    try:
        before = camera_aravis.list_devices()
    except CameraError as error:
        pytest.skip(str(error))
    already = [d["device_id"] for d in before if d["address"].startswith("127.")]
    if already:
        pytest.fail(f"a camera already answers on loopback ({', '.join(already)}): stop it, these tests start "
                    f"their own {FAKE_CAMERA}")
    log_path = tmp_path_factory.mktemp("aravis") / "fake-camera.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen([executable, "-i", "lo"], stdout=log, stderr=subprocess.STDOUT)
    try:
        time.sleep(0.3)  # let it bind its sockets: each look costs Aravis's 1 s discovery wait
        deadline = time.monotonic() + START_TIMEOUT_S
        while FAKE_ID not in [d["device_id"] for d in camera_aravis.list_devices()]:
            if process.poll() is not None:
                pytest.fail(f"{FAKE_CAMERA} exited with status {process.returncode}: {log_path.read_text()}")
            if time.monotonic() > deadline:
                pytest.fail(f"Aravis did not see {FAKE_ID} within {START_TIMEOUT_S:g} s of starting {FAKE_CAMERA}")
        yield process
    finally:
        process.terminate()
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture
def camera(fake_camera):
    """The simulator, opened by its Aravis id; closed after the test."""
    with AravisCamera(FAKE_ID) as opened:
        yield opened
    release_stale_connections()


def release_stale_connections():
    """Free now the Aravis objects that ``pytest.raises`` keeps in reference cycles (test frame, traceback).

    ``close()`` gives up the camera's control at once, but Aravis gives it up again when the object is
    finalised, and if another connection holds control by then, that write waits for its timeout (2.5 s).
    Plain ``except ... as error`` blocks break the cycle themselves; ``pytest.raises`` does not.
    """
    gc.collect()


def ramp(frame):
    """The simulator's documented pattern for ``frame`` (its frame id read from the first pixel)."""
    rows, cols = np.mgrid[:frame.image.shape[0], :frame.image.shape[1]]
    return (rows + cols + int(frame.image[0, 0])) % RAMP_MODULUS[frame.settings.pixel_format]


def grab(camera, timeout_s=3.0):
    """One software-triggered frame."""
    camera.software_trigger()
    return camera.acquire(timeout_s)


def test_info_names_the_fake_camera_and_its_sensor(camera):
    info = camera.info()
    assert info["backend"] == "aravis"
    assert info["device_id"] == FAKE_ID
    assert (info["vendor"], info["model"], info["serial"]) == ("Aravis", "Fake", "GV01")
    assert (info["sensor_width_px"], info["sensor_height_px"]) == (2048, 2048)
    assert info["address"] == "127.0.0.1" and info["protocol"] == "GigEVision"
    assert "Mono8" in info["pixel_formats"]
    assert set(info["pixel_formats"]) <= set(PIXEL_FORMATS)
    json.dumps(info)
    assert (camera.feature("SensorWidth"), camera.feature("SensorHeight")) == ("2048", "2048")
    with pytest.raises(CameraError, match=f"camera {FAKE_ID} has no feature NoSuchFeature"):
        camera.feature("NoSuchFeature")


def test_configure_applies_the_exposure_as_rounded_and_the_pixel_format(camera):
    for pixel_format in camera.info()["pixel_formats"]:
        asked = CameraSettings(exposure_s=0.0123456789, pixel_format=pixel_format)
        applied = camera.configure(asked)
        # The simulator keeps whole microseconds.
        assert applied.exposure_s == pytest.approx(0.012345, abs=1e-12)
        assert abs(applied.exposure_s - asked.exposure_s) < 1e-6
        assert float(camera.feature("ExposureTimeAbs")) == pytest.approx(applied.exposure_s * 1e6)
        assert camera.feature("PixelFormat") == pixel_format
        assert (applied.pixel_format, applied.trigger) == (pixel_format, "software")
        assert (camera.feature("TriggerMode"), camera.feature("TriggerSource")) == ("On", "Software")


@pytest.mark.parametrize("pixel_format", ["Mono8", "Mono16"])
def test_a_software_triggered_frame_is_the_fake_cameras_ramp(camera, pixel_format):
    if pixel_format not in camera.info()["pixel_formats"]:
        pytest.skip(f"{FAKE_ID} has no {pixel_format} (it offers {', '.join(camera.info()['pixel_formats'])})")
    applied = camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format=pixel_format))
    camera.start()
    before_s = time.monotonic()
    frame = grab(camera)
    assert frame.image.shape == (int(camera.feature("Height")), int(camera.feature("Width"))) == (512, 512)
    assert frame.image.dtype == (np.uint8 if pixel_format == "Mono8" else np.uint16)
    assert frame.image.flags.writeable and frame.image.flags.owndata
    assert frame.image.any() and np.unique(frame.image).size > 100
    np.testing.assert_array_equal(frame.image, ramp(frame))
    assert frame.settings == applied
    # The simulator stamps frames with the host's wall clock (ns).
    assert abs(frame.timestamp_s - time.time()) < 60.0
    assert before_s <= frame.host_time_s <= time.monotonic()
    assert frame.camera["device_id"] == FAKE_ID and frame.camera["sensor_width_px"] == 2048
    json.dumps(frame.metadata())


def test_consecutive_frames_have_increasing_timestamps(camera):
    camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8"))
    camera.start()
    first, second = grab(camera), grab(camera)
    assert second.timestamp_s > first.timestamp_s
    assert second.host_time_s > first.host_time_s
    # The next frame id: the ramp moves on by one.
    assert int(second.image[0, 0]) == (int(first.image[0, 0]) + 1) % RAMP_MODULUS["Mono8"]


def test_free_run_frames_come_without_triggers(camera):
    camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8", trigger="free-run"))
    assert camera.feature("TriggerMode") == "Off"
    camera.start()
    first, second = camera.acquire(3.0), camera.acquire(3.0)
    assert second.timestamp_s > first.timestamp_s
    np.testing.assert_array_equal(second.image, ramp(second))
    with pytest.raises(CameraError, match="software_trigger\\(\\) needs trigger='software'"):
        camera.software_trigger()


def test_configure_while_running_restarts_acquisition(camera):
    camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8"))
    camera.start()
    grab(camera)
    if "Mono16" in camera.info()["pixel_formats"]:
        camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono16"))
        frame = grab(camera)
        assert frame.image.dtype == np.uint16
        np.testing.assert_array_equal(frame.image, ramp(frame))


def test_an_unknown_camera_lists_the_cameras_aravis_sees(fake_camera):
    with pytest.raises(CameraError) as raised:
        AravisCamera("No-Such-Camera-42")
    assert "no camera 'No-Such-Camera-42' (by device id, serial, address or MAC address)" in str(raised.value)
    assert f"Aravis sees: {FAKE_ID} (GigEVision, address 127.0.0.1, serial GV01)" in str(raised.value)


def test_a_missing_pixel_format_or_exposure_says_what_the_camera_offers(camera):
    offered = camera.info()["pixel_formats"]
    missing = [f for f in PIXEL_FORMATS if f not in offered]
    assert missing, f"{FAKE_ID} offers every monochrome format"
    with pytest.raises(CameraError) as raised:
        camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format=missing[0]))
    message = str(raised.value)
    assert f"has no pixel format {missing[0]}" in message
    assert all(f in message for f in offered + ["BayerRG8", "RGB8"])
    with pytest.raises(CameraError, match="exposure 100 s is outside its limits 1e-05 .. 10 s"):
        camera.configure(CameraSettings(exposure_s=100.0, pixel_format="Mono8"))
    with pytest.raises(CameraError, match="configure\\(settings\\) before start\\(\\)"):
        camera.start()


def test_line_triggers_the_fake_camera_lacks(camera):
    with pytest.raises(CameraError) as raised:
        camera.configure(CameraSettings(exposure_s=RAMP_S, trigger="line"))
    assert "no trigger source Line1" in str(raised.value)
    assert "TriggerSource values: Line0, Software" in str(raised.value)
    with pytest.raises(CameraError, match="no TriggerActivation FallingEdge for Line0; it offers RisingEdge"):
        camera.configure(CameraSettings(exposure_s=RAMP_S, trigger="line", trigger_line="Line0",
                                        trigger_activation="FallingEdge"))
    # Line0 exists but nothing drives it: no frame comes.
    camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8", trigger="line", trigger_line="Line0"))
    assert (camera.feature("TriggerMode"), camera.feature("TriggerSource")) == ("On", "Line0")
    assert camera.feature("TriggerActivation") == "RisingEdge"
    camera.start()
    with pytest.raises(CameraError, match="no frame within 0.3 s \\(trigger='line'; no edge on Line0\\?\\)"):
        camera.acquire(0.3)


def test_calls_out_of_order_and_after_close(camera):
    with pytest.raises(CameraError, match="start\\(\\) before software_trigger\\(\\)"):
        camera.software_trigger()
    with pytest.raises(CameraError, match="start\\(\\) before acquire\\(\\)"):
        camera.acquire(1.0)
    camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8"))
    camera.start()
    camera.start()
    camera.stop()
    camera.stop()
    camera.close()
    camera.close()
    with pytest.raises(CameraError, match=f"camera {FAKE_ID} is closed"):
        camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8"))


def test_open_camera_by_id_serial_address_and_first(fake_camera):
    with open_camera(f"aravis:{FAKE_ID}") as camera:
        assert camera.info()["device_id"] == FAKE_ID
        camera.configure(CameraSettings(exposure_s=RAMP_S, pixel_format="Mono8"))
        camera.start()
        frame = grab(camera)
        np.testing.assert_array_equal(frame.image, ramp(frame))
    for name in ("GV01", "127.0.0.1"):
        with AravisCamera(name) as camera:
            assert camera.info()["device_id"] == FAKE_ID
    first = camera_aravis.list_devices()[0]["device_id"]
    with open_camera("aravis") as camera:
        assert camera.info()["device_id"] == first


def test_missing_pygobject_or_typelib_names_what_to_install(monkeypatch):
    monkeypatch.setattr(camera_aravis, "_aravis_modules", None)
    monkeypatch.setitem(sys.modules, "gi", None)
    with pytest.raises(CameraError) as raised:
        AravisCamera()
    assert "pip install 'pygobject<3.51'" in str(raised.value)
    assert "apt-get install aravis-tools gir1.2-aravis-0.8" in str(raised.value)

    def no_typelib(namespace, version):
        raise ValueError(f"Namespace {namespace} not available")

    monkeypatch.setitem(sys.modules, "gi", types.SimpleNamespace(require_version=no_typelib))
    with pytest.raises(CameraError, match="Aravis 0.8 GObject typelib \\(gir1.2-aravis-0.8: Namespace Aravis not "
                                          "available\\); install Aravis and PyGObject"):
        AravisCamera()


def _firmware_or_skip():
    from lensmotion.firmware import FirmwareUnavailableError, load_library

    try:
        load_library()
    except FirmwareUnavailableError as error:
        pytest.skip(f"firmware host library unavailable: {error}")


@pytest.mark.parametrize("direction", ["controller", "camera"])
def test_shoot_runs_the_program_and_the_fake_camera_together(fake_camera, tmp_path, direction, capsys):
    """`lensmotion shoot` with Aravis's simulated GigE camera and `emulate --pty`, whose wire socket stands in for
    the trigger cable in each direction: a stationary and a parabolic program, the frames and sidecars read back."""
    _firmware_or_skip()
    from lensmotion import designers, image_io
    from lensmotion.cli import main
    from lensmotion.emulator import EmulatorProcess

    designers.hold(0.3).save(tmp_path / "hold.json")
    designers.parabolic(0.3, 1000, 44).save(tmp_path / "parabola.json")
    socket = tmp_path / "wire.sock"
    with EmulatorProcess("--seed", 6, "--wire-socket", socket) as emulator:
        for name in ("hold", "parabola"):
            out = tmp_path / f"{name}.tif"
            assert main(["shoot", str(tmp_path / f"{name}.json"), "--port", emulator.path, "--camera",
                         f"aravis:{FAKE_ID}", "--wire", f"emulator:{socket}", "--trigger", direction, "--out",
                         str(out)]) == 0, capsys.readouterr().err
            frame, metadata = image_io.read_image(out)
            assert frame.shape == (512, 512) and frame.dtype == np.uint16 and np.unique(frame).size > 100
            assert metadata["trigger_direction"] == direction
            assert metadata["camera"]["camera"]["device_id"] == FAKE_ID
            assert metadata["camera"]["settings"]["exposure_s"] == pytest.approx(0.3)
            assert metadata["camera"]["settings"]["trigger"] == "software"  # the wire relays the cable
            assert metadata["run"]["ok"] and metadata["lens_path"]["n_samples"] == 300
            assert (tmp_path / metadata["telemetry_csv"]).is_file()
            assert metadata["program"]["name"] == ("hold" if name == "hold" else "parabolic")
            span = metadata["lens_path"]["position_max"][0] - metadata["lens_path"]["position_min"][0]
            assert span <= 6 if name == "hold" else abs(span - 1000) <= 20
        emulator.stop()
    release_stale_connections()
