"""The Cortex-M image executed: the port built for QEMU's netduinoplus2 (STM32F405), USART2 on a pty, driven from
the host with the ordinary CLI (and the Python API where the CLI has no command), and the port's critical section.

QEMU has no lens. Its ADC model makes up a value on every DR read, the last one plus 7 (12 bits): the tick reads X
then Y, so on firmware tick n the controller measures X = (14 n - 7) mod 4096 and Y = 14 n mod 4096, a sawtooth
over the whole range every 293 ticks. With the default tracking limit (256 positions for 100 ticks) that latches a
tracking fault about 0.1 s after power-on; the program tests switch the check off (``max_error_positions`` 0), and
one test checks the fault handling that the sawtooth causes. GPIO, RCC and the flash interface are unimplemented
devices in QEMU 7.2 (reads 0, writes ignored) and the flash is ROM: the trigger output does nothing, the trigger
input reads low, and the program store fails its read-back. docs/firmware.md, "The Cortex-M image on QEMU".

Runs where ``qemu-system-arm`` (with the netduinoplus2 machine) and the images built by scripts/firmware-check.sh
(build/firmware-arm, or ``LENSMOTION_CORTEX_M_BUILD``) are there; skips saying which is missing elsewhere.
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from lensmotion import pid_reference, protocol, units
from lensmotion.device import Device
from lensmotion.program import MotionProgram
from lensmotion.telemetry import Telemetry

ROOT = Path(__file__).resolve().parents[1]
BUILD = Path(os.environ.get("LENSMOTION_CORTEX_M_BUILD", ROOT / "build" / "firmware-arm"))
FIRMWARE_ELF = BUILD / "lensfw_netduinoplus2.elf"
CRITICAL_TEST_ELF = BUILD / "lensfw_critical_test.elf"
QEMU = shutil.which("qemu-system-arm")
CENTRE_Q8 = units.positions_to_fixed(units.CENTRE_POSITION)
ADC_MODULUS = 4096
# The host's retransmission timeout here. QEMU's USART takes one byte per turn of QEMU's main loop, which on a busy
# host now and then leaves a command's ack later than the 50 ms default (a real 500 kbaud line takes 0.4 ms).
ACK_TIMEOUT_MS = 500


def _missing_qemu():
    if QEMU is None:
        return ("qemu-system-arm not installed (Debian package qemu-system-arm; `make test` installs it as root with "
                "scripts/install-toolchains.sh)")
    machines = subprocess.run([QEMU, "-M", "help"], capture_output=True, text=True, timeout=30).stdout
    if not re.search(r"^netduinoplus2\s", machines, re.MULTILINE):
        return f"{QEMU} has no netduinoplus2 machine"
    return None


MISSING_QEMU = _missing_qemu()
pytestmark = pytest.mark.skipif(MISSING_QEMU is not None, reason=MISSING_QEMU or "")


def _need(elf):
    if not elf.is_file():
        pytest.skip(f"{elf} not built (scripts/firmware-check.sh builds it with arm-none-eabi-gcc)")


def _exit_with_parent():
    """In QEMU's process before exec (Linux): SIGTERM when the test process dies, so no emulator outlives a killed
    run."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG


class QemuBoard:
    """The firmware image on ``qemu-system-arm -M netduinoplus2``, USART1 to null and USART2 on a pty.

    The pty is held open for the board's life: QEMU polls a pty without a client only once a second, reading
    nothing and dropping what the firmware sends meanwhile, so every CLI call would otherwise start with up to a
    second of retransmissions.
    """

    def __init__(self, elf, log_path):
        self.log_path = Path(log_path)
        self._log = open(self.log_path, "w")
        self.process = subprocess.Popen(
            [QEMU, "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "null", "-serial", "pty",
             "-kernel", str(elf)], stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=_exit_with_parent if sys.platform == "linux" else None)
        self._holder = None
        self.path = self._wait_for_pty(20.0)
        self._holder = os.open(self.path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self._holder)
        self._wait_for_the_firmware(10.0)

    def _wait_for_pty(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = re.search(r"char device redirected to (/dev/pts/\d+) \(label serial1\)", self.log_path.read_text())
            if found:
                return found.group(1)
            if self.process.poll() is not None:
                break
            time.sleep(0.02)
        self.close()
        raise RuntimeError(f"QEMU gave no pty for USART2: {self.log_path.read_text()!r}")

    def _wait_for_the_firmware(self, timeout_s):
        """Probe with an identify frame every 0.1 s until its identify_response comes back, then read until the
        line is quiet. QEMU finds the pty without a client at start-up and looks again only on its 1 s poll (or when
        the firmware writes); a host that talked to it before then would start with a pile of retransmissions."""
        probe = protocol.encode_frame("identify", 0)
        decoder = protocol.FrameDecoder()
        deadline = time.monotonic() + timeout_s
        answered = False
        undecodable = 0
        while time.monotonic() < deadline:
            if not answered:
                os.write(self._holder, probe)
            quiet_until = time.monotonic() + (0.2 if answered else 0.1)
            heard = False
            while time.monotonic() < quiet_until:
                if select.select([self._holder], [], [], 0.01)[0]:
                    data = os.read(self._holder, 4096)
                    heard = heard or bool(data)
                    for event in decoder.feed(data):
                        answered = answered or getattr(event, "name", None) == "identify_response"
                        undecodable += isinstance(event, protocol.FrameError)
            if answered and not heard:
                return
        self.close()
        if undecodable:
            raise RuntimeError(f"the firmware's frames do not decode here ({undecodable} framing errors): the image "
                               f"is older than the protocol; rebuild it (scripts/firmware-check.sh)")
        raise RuntimeError(f"the firmware does not answer on {self.path}: {self.log_path.read_text()!r}")

    def close(self):
        if self._holder is not None:
            os.close(self._holder)
            self._holder = None
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=5)
        self._log.close()


@pytest.fixture
def board(tmp_path):
    """A freshly powered-on board (its own QEMU), killed with its process group at the end."""
    _need(FIRMWARE_ELF)
    qemu = QemuBoard(FIRMWARE_ELF, tmp_path / "qemu.log")
    try:
        yield qemu
    finally:
        qemu.close()


def _device_cli(action, *args, timeout=60):
    """``lensmotion device ACTION ... --ack-timeout-ms ACK_TIMEOUT_MS``."""
    return subprocess.run([sys.executable, "-m", "lensmotion", "device", action, *map(str, args), "--ack-timeout-ms",
                           str(ACK_TIMEOUT_MS)], capture_output=True, text=True, timeout=timeout)


def _device(board):
    return Device(board.path, ack_timeout_s=ACK_TIMEOUT_MS / 1e3)


def _tracking_check(lens, axis, max_error_positions, *, keep_inbox=False):
    """configure_axis with the compiled-in gains and the given tracking limit (0: no check); with ``keep_inbox``
    through the link alone (Device.configure_axis would take the telemetry that arrives meanwhile)."""
    fields = pid_reference.configure_axis_fields(axis, pid_reference.default_fixed_gains(axis),
                                                 max_error_positions=max_error_positions)
    if keep_inbox:
        _send(lens, "configure_axis", **fields)
    else:
        lens.configure_axis(**fields)


def _ready(lens):
    """Identify, switch the tracking check off on both axes (the ADC model is a sawtooth), clear the power-on fault."""
    lens.connect()
    for axis in (0, 1):
        _tracking_check(lens, axis, 0)
    lens.command("clear_fault")
    status = lens.status()
    assert (status["state"], status["fault"]) == ("idle", "none"), status


def _send(lens, message, /, **fields):
    """One command through the link alone, leaving what arrives unprompted in ``lens.link.inbox``."""
    assert lens.link.request(message, **fields) == "ok", message


def _listen(lens, frames, until, timeout_s):
    """Read without sending (the host is silent) until ``until(frames)`` or ``timeout_s``; frames are appended."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        lens.link.pump(0.01)
        while lens.link.inbox:
            frames.append(lens.link.inbox.popleft())
        if until(frames):
            return True
    return False


def _named(frames, name):
    return [frame for frame in frames if frame.name == name]


def _adc_model(ticks):
    """What QEMU's ADC model gives the tick of each firmware tick number: X, Y."""
    ticks = np.asarray(ticks, dtype=np.int64)
    return np.stack([(14 * ticks - 7) % ADC_MODULUS, (14 * ticks) % ADC_MODULUS], axis=-1)


def _long_program(lens, x=1000, y=3000, to_x=1000, to_y=3000, ticks=60_000):
    _send(lens, "move_now", x_positions_q8=x * 256, y_positions_q8=y * 256)
    _send(lens, "move_linear", x_positions_q8=to_x * 256, y_positions_q8=to_y * 256, duration_ticks=ticks)
    _send(lens, "start", trigger_delay_ticks=0, trigger_ticks=0, total_moves=0)


def _expected_reference_q8(messages):
    """The sequencer's reference per program tick: a move_now for one tick, then r0 + floor(delta j / K)."""
    refs = []
    current = None
    for message in messages:
        target = np.array([message["x_positions_q8"], message["y_positions_q8"]], dtype=np.int64)
        if message.name == "move_now":
            refs.append(target)
        elif message.name == "move_linear":
            ticks = int(message["duration_ticks"])
            steps = np.arange(1, ticks + 1, dtype=np.int64)[:, None]
            refs.extend(current + ((target - current) * steps) // ticks)
        current = target
    return np.array(refs)


# ------------------------------------------------------------------------------------------------- self-test
def test_critical_section_delays_a_tick_and_the_old_tickint_masking_loses_it():
    """D9 by execution (-icount shift=0, semihosting): a SysTick count to zero inside hal_critical_enter/exit runs
    its handler once at the exit; the implementation before D9 (TICKINT cleared) loses it under QEMU too."""
    _need(CRITICAL_TEST_ELF)
    run = subprocess.run([QEMU, "-M", "netduinoplus2", "-nographic", "-semihosting", "-icount", "shift=0",
                          "-monitor", "none", "-serial", "none", "-kernel", str(CRITICAL_TEST_ELF)],
                         capture_output=True, text=True, timeout=60)
    output = run.stdout + run.stderr
    assert run.returncode == 0 and "critical-test PASS" in output, output
    results = dict(re.findall(r"^critical-test (\S+) (\d+) ok$", output, re.MULTILINE))
    assert results == {
        "ticks-in-10ms": results.get("ticks-in-10ms"),  # 10 or 11: SysTick's reload from the 168 MHz SYSCLK
        "port-ticks-inside": "0", "port-pending-inside": "1", "port-ticks-after-exit": "1",
        "port-ticks-next-period": "2", "port-nested-primask": "1",
        "old-tickint-ticks-inside": "0", "old-tickint-pending-inside": "0", "old-tickint-ticks-after-exit": "0",
        "old-tickint-ticks-next-period": "1",
    }, output
    assert results["ticks-in-10ms"] in ("10", "11")


# ------------------------------------------------------------------------------------------------- the image
def test_device_status_identifies_the_image_and_its_power_on_tracking_fault(board):
    run = _device_cli("status", "--port", board.path, "--json")
    assert run.returncode == 0, run.stdout + run.stderr
    reply = json.loads(run.stdout)
    identity = reply["identity"]
    assert (identity["protocol_version"], identity["protocol_hash"]) == (
        protocol.SPEC.constants["PROTOCOL_VERSION"], protocol.PROTOCOL_HASH), "rebuild the image (firmware-check.sh)"
    assert (identity["tick_hz"], identity["queue_capacity"]) == (1000, 64)
    status = reply["status"]
    # The sawtooth left the centre by more than 256 positions for over 100 ticks right after power-on.
    assert (status["state"], status["fault"], status["queue_depth"]) == ("fault", "tracking", 0)
    assert (status["ref_x_positions_q8"], status["ref_y_positions_q8"]) == (CENTRE_Q8, CENTRE_Q8)
    assert [status["measured_x_positions"], status["measured_y_positions"]] == _adc_model(status["tick"]).tolist()
    table = _device_cli("status", "--port", board.path)
    assert table.returncode == 0, table.stdout + table.stderr
    assert re.search(rf"^protocol_hash\s+{protocol.PROTOCOL_HASH:#010x}$", table.stdout, re.MULTILINE), table.stdout


def test_device_run_uploads_starts_and_streams_every_tick(board, tmp_path):
    program = MotionProgram.load(_parabola(tmp_path))
    messages = program.to_messages()
    with _device(board) as lens:
        _ready(lens)
    trace = tmp_path / "trace.csv"
    run = _device_cli("run", tmp_path / "parabola.json", "--port", board.path, "--json", "--trace", trace)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads(run.stdout)
    assert summary["ok"] and summary["completed"] and summary["faults"] == [] and summary["refusals"] == []
    assert summary["commands_sent"] == len(messages) - 1
    assert summary["program_done"]["reason"] == "completed"
    assert summary["program_done"]["commands"] == len(messages) - 1
    # The firmware recorded and sent a sample every tick (none dropped from its ring). The host receives every one
    # unless a retransmission timeout made it discard a partly received frame, which it counts as a framing error.
    assert summary["status"]["telemetry_dropped"] == 0
    lost = summary["telemetry_lost"]
    assert lost <= summary["link"]["frame_errors"], summary["link"]
    lines = [line for line in trace.read_text().splitlines() if not line.startswith("#")]
    columns = lines[0].split(",")
    table = np.array([[float(value) for value in line.split(",")] for line in lines[1:]])
    column = {name: table[:, i] for i, name in enumerate(columns)}
    tick = column["firmware_tick"].astype(np.int64)
    assert np.all(np.diff(tick) >= 1) and tick[-1] - tick[0] + 1 == tick.size + lost
    running = column["running"] == 1
    program_tick = column["program_tick"][running].astype(np.int64)
    assert np.all((program_tick >= 0) & (program_tick < program.duration_ticks))
    assert program_tick.size >= program.duration_ticks - lost
    reference_q8 = np.stack([column["ref_x"][running], column["ref_y"][running]], axis=-1) * 256
    np.testing.assert_array_equal(reference_q8, _expected_reference_q8(messages[:-1])[program_tick])
    start = messages[-1]
    window = np.arange(start["trigger_delay_ticks"], start["trigger_delay_ticks"] + start["trigger_ticks"])
    triggered = column["program_tick"][column["trigger"] == 1]
    assert set(triggered) <= set(window) and triggered.size >= window.size - lost
    measured = np.stack([column["measured_x"], column["measured_y"]], axis=-1)
    np.testing.assert_array_equal(measured, _adc_model(tick))  # the ADC model's sawtooth, every tick

    # 1 kHz of emulated time. Without -icount QEMU's virtual clock is the host's: SysTick expires every 1 ms of
    # host time, and the handler runs once per expiry unless QEMU's vCPU thread was off the host CPU for more than
    # a period (expiries then merge in the one pending bit). Bounds: a 10x clock error either way fails.
    with _device(board) as lens:
        lens.connect()
        before, began = lens.status()["tick"], time.monotonic()
        time.sleep(1.0)
        after, ended = lens.status()["tick"], time.monotonic()
    rate = (after - before) / (ended - began)
    assert 200 <= rate <= 1100, f"{rate:.0f} ticks per second of host time"


def _parabola(folder):
    from lensmotion import designers

    path = folder / "parabola.json"
    designers.parabolic(0.1, 1000, 8).save(path)
    return path


def test_watchdog_latches_link_lost_when_the_host_goes_silent(board):
    with _device(board) as lens:
        _ready(lens)
        _long_program(lens)
        last_frame_tick = lens.status()["tick"]  # get_status is the last frame the firmware hears
        frames = []
        silent_since = time.monotonic()
        assert _listen(lens, frames, lambda got: _named(got, "fault_report") and _named(got, "program_done"), 5.0)
        silent_s = time.monotonic() - silent_since
        report = _named(frames, "fault_report")[0]
        done = _named(frames, "program_done")[0]
        assert protocol.SPEC.enum_label("fault", report["fault"]) == "link_lost"
        assert 495 <= report["tick"] - last_frame_tick <= 510  # the default 500-tick watchdog
        assert silent_s >= 0.45  # 500 ticks take at least 0.5 s of host time (ticks can be lost, never gained)
        assert protocol.SPEC.enum_label("done_reason", done["reason"]) == "fault"
        status = lens.status()
        assert (status["state"], status["fault"], status["queue_depth"]) == ("fault", "link_lost", 0)
        assert (status["ref_x_positions_q8"], status["ref_y_positions_q8"]) == (CENTRE_Q8, CENTRE_Q8)
        lens.command("clear_fault")
        status = lens.status()
        assert (status["state"], status["fault"], status["queue_depth"]) == ("idle", "none", 0)


def test_stop_ends_the_program_and_holds_the_reference(board):
    with _device(board) as lens:
        _ready(lens)
        _long_program(lens, x=1000, y=3000, to_x=3000, to_y=1000)
        time.sleep(0.1)
        assert lens.status()["state"] == "running"
        _send(lens, "stop")  # Device.stop() sends the same; through the link its program_done stays in the inbox
        frames = []
        assert _listen(lens, frames, lambda got: _named(got, "program_done"), 2.0)
        done = _named(frames, "program_done")[0]
        assert protocol.SPEC.enum_label("done_reason", done["reason"]) == "stopped"
        status = lens.status()
        assert (status["state"], status["fault"], status["queue_depth"]) == ("idle", "none", 0)
        held = (status["ref_x_positions_q8"], status["ref_y_positions_q8"])
        assert 1000 * 256 < held[0] < 2000 * 256 and 2000 * 256 < held[1] < 3000 * 256  # on the ramp
        time.sleep(0.05)
        status = lens.status()
        assert (status["ref_x_positions_q8"], status["ref_y_positions_q8"]) == held


def test_tracking_fault_from_the_adc_model_is_handled_and_cleared(board):
    """With the default limit (256 positions, 100 ticks) the sawtooth faults X while a program runs: the fault is
    reported, the program ends, the queue empties, the reference goes to the centre; clear_fault returns to idle,
    where the sawtooth faults again; with the check off the controller stays idle."""
    with _device(board) as lens:
        _ready(lens)
        lens.configure_system(0)  # the waits below are silent: no link watchdog here
        _send(lens, "telemetry_enable", enable=1, decimation_ticks=1)
        _long_program(lens, x=1000, y=3000)
        _tracking_check(lens, 0, 256, keep_inbox=True)
        frames = []
        assert _listen(lens, frames, lambda got: _named(got, "fault_report") and _named(got, "program_done"), 3.0)
        report = _named(frames, "fault_report")[0]
        done = _named(frames, "program_done")[0]
        assert (protocol.SPEC.enum_label("fault", report["fault"]), report["axis"]) == ("tracking", 0)
        assert (protocol.SPEC.enum_label("done_reason", done["reason"]),
                protocol.SPEC.enum_label("fault", done["fault"])) == ("fault", "tracking")
        _listen(lens, frames, lambda got: False, 0.05)  # the samples after the fault
        status = lens.status()
        assert (status["state"], status["fault"], status["queue_depth"]) == ("fault", "tracking", 0)
        assert (status["ref_x_positions_q8"], status["ref_y_positions_q8"]) == (CENTRE_Q8, CENTRE_Q8)

        tel = Telemetry.from_samples([frame.fields for frame in _named(frames, "telemetry")])
        assert tel.lost_samples <= lens.link.stats.frame_errors  # see the device run test
        np.testing.assert_array_equal(tel.measured, _adc_model(tel.firmware_tick))
        fault_tick = report["tick"]
        before = (tel.firmware_tick >= fault_tick - 100) & (tel.firmware_tick < fault_tick)
        after = tel.firmware_tick >= fault_tick
        assert before.sum() >= 100 - tel.lost_samples and after.any(), "telemetry from before and after the fault"
        # The 100 ticks before: running at (1000, 3000), X off by more than 256 positions on every one.
        assert tel.running[before].all() and not tel.faulted[before].any()
        np.testing.assert_array_equal(tel.reference[before], np.tile([1000, 3000], (before.sum(), 1)))
        assert np.all(np.abs(tel.reference[before, 0] - tel.measured[before, 0]) > 256)
        # From the fault's tick on: faulted, not running, both references at the centre.
        assert tel.faulted[after].all() and not tel.running[after].any()
        assert np.all(tel.reference[after] == units.CENTRE_POSITION)

        lens.link.inbox.clear()
        _send(lens, "clear_fault")
        frames = []
        assert _listen(lens, frames, lambda got: _named(got, "fault_report"), 3.0)
        again = _named(frames, "fault_report")[0]
        assert (protocol.SPEC.enum_label("fault", again["fault"]), again["axis"]) == ("tracking", 0)
        tel = Telemetry.from_samples([frame.fields for frame in _named(frames, "telemetry")])
        idle = ~tel.faulted & ~tel.running
        # Idle at the centre until X has been off by more than 256 positions for 100 ticks, then faulted again.
        assert np.all(tel.firmware_tick[idle] < again["tick"]) and np.all(tel.faulted[tel.firmware_tick >= again["tick"]])
        last_100 = np.arange(again["tick"] - 100, again["tick"])
        assert np.isin(tel.firmware_tick[idle], last_100).sum() >= 100 - tel.lost_samples
        assert np.all(np.abs(units.CENTRE_POSITION - _adc_model(last_100)[:, 0]) > 256)
        assert np.all(tel.reference[idle] == units.CENTRE_POSITION)

        _send(lens, "telemetry_enable", enable=0, decimation_ticks=1)
        _tracking_check(lens, 0, 0)
        lens.command("clear_fault")
        time.sleep(0.3)
        status = lens.status()
        assert (status["state"], status["fault"]) == ("idle", "none")


def test_device_store_fails_cleanly_on_the_unmodelled_flash(board, tmp_path):
    """QEMU's flash is ROM and its flash interface reads 0 (never busy, no error): the erase 'succeeds', the first
    move's read-back differs, and the controller refuses it with store_failed; the store holds no program."""
    with _device(board) as lens:
        _ready(lens)
    began = time.monotonic()
    run = _device_cli("store", _parabola(tmp_path), "--port", board.path, "--json", timeout=30)
    assert run.returncode != 0 and "Traceback" not in run.stderr, run.stdout + run.stderr
    assert "store_failed" in run.stderr and "holds no valid program" in run.stderr, run.stderr
    assert time.monotonic() - began < 20
    stored = _device_cli("stored", "--port", board.path, "--json")
    assert stored.returncode == 0, stored.stdout + stored.stderr
    info = json.loads(stored.stdout)
    assert not info["valid"] and not info["armed"] and info["runs"] == 0 and info["edges_ignored"] == 0
    status = _device_cli("status", "--port", board.path, "--json")
    assert json.loads(status.stdout)["status"]["state"] == "idle"
