"""One shot on the rig: the lens program and the camera's exposure together, in either trigger direction.

``controller`` (the paper's direction): the controller's trigger output, asserted with the exposure window of
the program it runs, starts the camera's exposure (camera in ``line`` trigger mode, its trigger input wired to
the controller's output). ``camera`` (the hot shoe): the program is stored in the controller and armed; the
host triggers the camera, and the camera's hot-shoe/exposure-active output, wired to the controller's trigger
input, starts the program with no host in the loop. Either way the controller's telemetry of the exposure is
kept, and the frame is written with a sidecar (program, optics, camera settings and facts, the run, the
telemetry CSV) that ``lensmotion calibrate`` and ``deblur --calibration auto`` read like a simulated capture's.

The emulator has no cables: with a :class:`lensmotion.wires.WireClient` (``--wire emulator:PATH``) the host
relays them, so a camera in ``software`` trigger mode is triggered when the emulated controller's output rises,
and the emulated input is pulsed when the camera is triggered. The simulated camera renders its frame from the
lens path of the telemetry (:func:`lensmotion.camera_sim.lens_path_from_telemetry`).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

from lensmotion import units
from lensmotion.camera import CameraError, CameraSettings

__all__ = ["TRIGGER_DIRECTIONS", "ShootError", "Shot", "shoot", "save_shot"]

#: Who starts whom: ``controller`` (its output triggers the camera) or ``camera`` (its hot shoe starts the
#: stored program).
TRIGGER_DIRECTIONS = ("controller", "camera")


class ShootError(RuntimeError):
    """The shot failed: the program did not run as asked, or no frame came."""


@dataclass(frozen=True)
class Shot:
    """A frame and the run of the lens program that made it.

    Attributes
    ----------
    frame : lensmotion.camera.Frame
    run : lensmotion.device.RunResult
        The controller's run, its telemetry included.
    direction : str
        One of :data:`TRIGGER_DIRECTIONS`.
    lens_path : lensmotion.capture.LensPath or None
        The measured lens path of the exposure from the telemetry (None when samples of it were lost).
    """

    frame: object
    run: object
    direction: str
    lens_path: object

    def metadata(self, program, optics, telemetry_file=None):
        """The sidecar of the frame (JSON-ready).

        Parameters
        ----------
        program : lensmotion.program.MotionProgram
        optics : lensmotion.units.Optics
            Image shift per lens position of this lens and camera (the calibration key uses it).
        telemetry_file : str, optional
            Name of the telemetry CSV beside the frame.

        Returns
        -------
        dict
        """
        return {
            "kind": "lensmotion-shot",
            "trigger_direction": self.direction,
            "program": program.to_dict(),
            "optics": optics.to_dict(),
            "exposure_s": self.frame.settings.exposure_s,
            "camera": self.frame.metadata(),
            "run": self.run.summary(),
            "telemetry_csv": telemetry_file,
            "lens_path": None if self.lens_path is None else self.lens_path.summary(),
        }


def _relay_output_to_camera(wire, camera, timeout_s, failures):
    """Wire: trigger the camera when the controller's trigger output rises (the controller-to-camera cable)."""
    try:
        if wire.wait_output(True, timeout_s) is None:
            failures.append("the controller's trigger output never rose")
            return
        camera.software_trigger()
    except (CameraError, OSError) as error:
        failures.append(str(error))


def shoot(program, device, camera, *, direction="controller", pixel_format="Mono16", wire=None, timeout_s=None,
          trigger_activation="RisingEdge"):
    """Run ``program`` on the controller and take one frame of its exposure.

    Parameters
    ----------
    program : lensmotion.program.MotionProgram
    device : lensmotion.device.Device
        The controller, connected or not.
    camera : lensmotion.camera.Camera
    direction : {'controller', 'camera'}, optional
        Who triggers whom (default ``controller``, the paper's).
    pixel_format : str, optional
        Camera pixel format (default ``Mono16``).
    wire : lensmotion.wires.WireClient, optional
        The emulator's trigger wires; without it the cables of a real rig are assumed.
    timeout_s : float, optional
        Longest wait for the frame after the program's end (default 2 s plus the exposure).
    trigger_activation : {'RisingEdge', 'FallingEdge'}, optional
        Edge of the controller's output that starts a ``line``-triggered camera (default rising).

    Returns
    -------
    Shot

    Raises
    ------
    ShootError
        The run failed, or no frame came.
    """
    from lensmotion.camera_sim import SimulatedCamera, lens_path_from_telemetry
    from lensmotion.device import DeviceError

    if direction not in TRIGGER_DIRECTIONS:
        raise ValueError(f"direction must be 'controller' or 'camera', got {direction!r}")
    simulated = isinstance(camera, SimulatedCamera)
    frame_timeout_s = 2.0 + program.exposure_s if timeout_s is None else float(timeout_s)
    # Over real cables a controller-triggered camera waits for its line; otherwise the host triggers it.
    line = direction == "controller" and wire is None and not simulated
    settings = camera.configure(CameraSettings(exposure_s=program.exposure_s, pixel_format=pixel_format,
                                               trigger="line" if line else "software",
                                               trigger_activation=trigger_activation))
    camera.start()
    failures = []
    try:
        if direction == "controller":
            relay = None
            if wire is not None:
                relay = threading.Thread(target=_relay_output_to_camera,
                                         args=(wire, camera, program.duration_ticks * units.TICK_S + 2.0, failures),
                                         daemon=True)
                relay.start()
            elif simulated:
                camera.software_trigger()
            try:
                run = device.run_program(program)
            except DeviceError as error:
                raise ShootError(f"the controller did not run {program.name or 'the program'}: {error}") from None
            if relay is not None:
                relay.join(frame_timeout_s)
        else:
            try:
                device.store_program(program, arm=True)
            except DeviceError as error:
                raise ShootError(f"cannot store {program.name or 'the program'} in the controller: {error}") from None

            def expose():
                camera.software_trigger()
                if wire is not None:  # the camera's exposure-active output goes to the controller's input
                    wire.pulse_input(active_high=False, width_s=0.01)

            try:
                run = device.watch_stored_run(program, timeout_s=frame_timeout_s + program.duration_ticks * units.TICK_S,
                                              on_ready=expose)
            except DeviceError as error:
                raise ShootError(f"the stored program did not run: {error}") from None
        if failures:
            raise ShootError(f"the camera was not triggered: {'; '.join(failures)}")
        if not run.ok:
            raise ShootError(f"the lens program did not run cleanly: {run.summary()}")
        try:
            lens_path = lens_path_from_telemetry(run.telemetry, settings.exposure_s)
        except CameraError:
            lens_path = None
        if simulated:
            if lens_path is None:
                raise ShootError("the telemetry of the exposure is incomplete: the simulated camera cannot render it")
            camera.expose(lens_path)
        started = time.monotonic()
        try:
            frame = camera.acquire(frame_timeout_s)
        except CameraError as error:
            raise ShootError(f"no frame from the camera within {time.monotonic() - started:.1f} s: {error}") from None
    finally:
        camera.stop()
    return Shot(frame=frame, run=run, direction=direction, lens_path=lens_path)


def save_shot(shot, program, out_path, *, optics=None):
    """Write the frame (16-bit TIFF or PNG, 8-bit for Mono8) with its sidecar and the telemetry CSV beside it.

    The telemetry goes to ``<out>.telemetry.csv`` first; the frame and its ``<out>.json`` sidecar are then written
    atomically (:func:`lensmotion.image_io.write_image`).

    Parameters
    ----------
    shot : Shot
    program : lensmotion.program.MotionProgram
    out_path : str or os.PathLike
        ``.tif``/``.tiff``/``.png``.
    optics : lensmotion.units.Optics, optional
        Image shift per lens position (default the simulated camera's, else ``Optics()``).

    Returns
    -------
    dict
        ``{"frame": path, "sidecar": path, "telemetry": path}``.
    """
    from lensmotion.image_io import check_format, sidecar_path, write_image

    out_path = Path(out_path)
    check_format(out_path, shot.frame.image.dtype)
    if optics is None:
        optics = units.Optics(**shot.frame.camera["optics"]) if "optics" in shot.frame.camera else units.Optics()
    telemetry_path = out_path.with_name(out_path.name + ".telemetry.csv")
    shot.run.save_trace(telemetry_path)
    write_image(out_path, shot.frame.image, metadata=shot.metadata(program, optics, telemetry_path.name))
    return {"frame": out_path, "sidecar": sidecar_path(out_path), "telemetry": telemetry_path}
