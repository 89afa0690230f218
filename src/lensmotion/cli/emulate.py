"""`lensmotion emulate`: the firmware and the lens model in real time on a pseudo-terminal (or a serial port)."""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from pathlib import Path

from lensmotion.cli import CliError
from lensmotion.cli.argtypes import probability, seed
from lensmotion.link import DEFAULT_BAUDRATE

__all__ = ["register", "run"]


def register(subparsers):
    """Add the ``emulate`` sub-command."""
    parser = subparsers.add_parser(
        "emulate",
        help="emulate a lens controller on a pseudo-terminal",
        description="Run the host build of the lens firmware against the physical lens model in real time (1 kHz "
                    "ticks on the wall clock) behind a serial line. With --pty (default) the line is a new "
                    "pseudo-terminal whose path is printed as the first line of stdout; any serial client, "
                    "e.g. `lensmotion device run --port PATH`, talks to it as to hardware. On exit (Ctrl-C, "
                    "SIGTERM or --exit-after-s) one JSON line of statistics follows on stdout.",
    )
    line = parser.add_mutually_exclusive_group()
    line.add_argument("--pty", action="store_true", help="expose the emulator on a new pseudo-terminal (default)")
    line.add_argument("--port", metavar="PATH", help="use this serial port or pyserial URL instead of a pty")
    parser.add_argument("--baudrate", type=int, default=DEFAULT_BAUDRATE,
                        help="line speed with --port (default %(default)s, the controller's)")
    parser.add_argument("--seed", type=seed, default=None,
                        help="seed of the lens model and the fault draws (a whole number >= 0; default a fresh "
                             "one, recorded in the exit statistics and --record)")
    parser.add_argument("--drop-rate", type=probability, default=0.0, metavar="P",
                        help="probability a byte is lost, each direction")
    parser.add_argument("--corrupt-rate", type=probability, default=0.0, metavar="P",
                        help="probability a byte is corrupted, each direction")
    parser.add_argument("--duplicate-rate", type=probability, default=0.0, metavar="P",
                        help="probability a byte is sent twice, each direction")
    parser.add_argument("--delay-ms", type=int, default=0, metavar="MS",
                        help="latency added to delayed bytes, whole ms, each direction")
    parser.add_argument("--delay-rate", type=probability, default=1.0, metavar="P",
                        help="probability a byte is delayed by --delay-ms (default 1: a constant latency)")
    parser.add_argument("--cut-host-after-s", type=float, default=None, metavar="S",
                        help="a host that disappears: drop every byte from the host from S seconds after "
                             "--cut-host-from on (the firmware's link watchdog must then stop the motion)")
    parser.add_argument("--cut-host-from", choices=("program", "emulator"), default="program",
                        help="what --cut-host-after-s counts from: the tick the firmware starts running a program "
                             "(default) or the emulator's start")
    parser.add_argument("--store", metavar="FILE",
                        help="keep the controller's program store (its flash) in FILE: loaded at start if it exists, "
                             "written after each change, so a stored program survives a restart")
    parser.add_argument("--hot-shoe-every-s", type=float, default=None, metavar="S",
                        help="pulse the trigger input every S seconds like a camera's hot shoe (low for "
                             "--hot-shoe-pulse-ms: a contact closing to ground)")
    parser.add_argument("--hot-shoe-pulse-ms", type=int, default=10, metavar="MS",
                        help="length of each hot-shoe pulse, whole ms (default %(default)s)")
    parser.add_argument("--hot-shoe-active-high", action="store_true",
                        help="pulse high instead (a push-pull exposure-active output; the input idles low)")
    parser.add_argument("--wire-socket", metavar="PATH",
                        help="offer the trigger input and output on this Unix datagram socket, standing in for the "
                             "rig's trigger cables (lensmotion.wires; used by `lensmotion shoot --wire`)")
    parser.add_argument("--exit-after-s", type=float, default=None, metavar="S",
                        help="stop after this much wall-clock time")
    parser.add_argument("--record", metavar="OUT.npz",
                        help="on exit, write the per-tick controller record and the received bytes (for replay)")
    parser.set_defaults(handler=run)


def run(args):
    """Handle ``lensmotion emulate``."""
    from lensmotion.emulator import Emulator
    from lensmotion.line_faults import FaultConfig
    from lensmotion.ports import PtyPort, SerialPort
    from lensmotion.firmware import FirmwareUnavailableError
    from lensmotion.wires import WireError

    if args.exit_after_s is not None and not (math.isfinite(args.exit_after_s) and args.exit_after_s > 0):
        raise CliError("--exit-after-s must be a positive number of seconds")
    if args.delay_ms < 0:
        raise CliError("--delay-ms must not be negative")
    if args.cut_host_after_s is not None and not (math.isfinite(args.cut_host_after_s) and args.cut_host_after_s >= 0):
        raise CliError("--cut-host-after-s must be a non-negative number of seconds")
    for option, value in (("--record", args.record), ("--store", args.store), ("--wire-socket", args.wire_socket)):
        if value:
            folder = Path(value).parent
            if not (folder if str(folder) else Path(".")).is_dir():
                raise CliError(f"folder of {option} {value} does not exist")
    if args.hot_shoe_every_s is not None and not (math.isfinite(args.hot_shoe_every_s) and args.hot_shoe_every_s > 0):
        raise CliError("--hot-shoe-every-s must be a positive number of seconds")
    if args.hot_shoe_pulse_ms < 1:
        raise CliError("--hot-shoe-pulse-ms must be at least 1")
    faults = FaultConfig(drop_rate=args.drop_rate, corrupt_rate=args.corrupt_rate,
                         duplicate_rate=args.duplicate_rate, delay_ticks=args.delay_ms, delay_rate=args.delay_rate)
    port = SerialPort(args.port, args.baudrate) if args.port else PtyPort()
    try:
        emulator = Emulator(port, rng=args.seed, h2f=faults, f2h=faults, record=bool(args.record),
                            cut_host_after_s=args.cut_host_after_s, cut_host_from=args.cut_host_from,
                            store_path=args.store, hot_shoe_every_s=args.hot_shoe_every_s,
                            hot_shoe_pulse_s=args.hot_shoe_pulse_ms / 1e3,
                            hot_shoe_active_high=args.hot_shoe_active_high, wire_socket=args.wire_socket)
    except (FirmwareUnavailableError, WireError, ValueError, OSError) as error:
        port.close()
        raise CliError(str(error)) from error
    stopping = threading.Event()

    def request_stop(signum, frame):
        stopping.set()

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(port.path, flush=True)
        print(f"lensmotion emulate: seed {emulator.seed}", file=sys.stderr, flush=True)
        stats = emulator.run(duration_s=args.exit_after_s, stop=stopping.is_set)
        if args.record:
            emulator.save_recording(args.record)
    finally:
        emulator.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        port.close()
    print(json.dumps(stats.to_dict()), flush=True)
    if stats.overruns:
        print(f"lensmotion emulate: {stats.overruns} of {stats.ticks} ticks ran late (max lag "
              f"{stats.max_lag_ms:.1f} ms)", file=sys.stderr)
    return 0
