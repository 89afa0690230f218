"""`lensmotion device run|status|dump`: run a motion program on a lens controller over a serial port."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError
from lensmotion.cli.table import format_rows
from lensmotion.link import DEFAULT_BAUDRATE

__all__ = ["register", "run_program", "show_status", "status_rows", "dump_program"]


def _add_link_options(parser):
    parser.add_argument("--port", required=True, metavar="PATH",
                        help="serial port or pyserial URL (e.g. the path `lensmotion emulate` prints)")
    parser.add_argument("--baudrate", type=int, default=DEFAULT_BAUDRATE,
                        help="line speed (default %(default)s, the controller's; a pseudo-terminal ignores it)")
    parser.add_argument("--ack-timeout-ms", type=float, default=50.0, metavar="MS",
                        help="retransmit a frame not acknowledged within this time (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def register(subparsers):
    """Add the ``device`` sub-command with its ``run``, ``status`` and ``dump`` actions."""
    parser = subparsers.add_parser(
        "device",
        help="talk to a lens controller on a serial port",
        description="Run motion programs on a lens controller (real hardware or `lensmotion emulate`) over the "
                    "acknowledged serial protocol, read its status, or show the frames a program becomes.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    run = actions.add_parser("run", help="upload a program, run it, stream its telemetry",
                             description="Identify the controller, upload PROGRAM.json, start it with the exposure "
                                         "trigger, stream the 1 kHz telemetry and report faults and retransmissions.")
    run.add_argument("program", metavar="PROGRAM.json", help="motion program file (from `lensmotion design --save`)")
    _add_link_options(run)
    run.add_argument("--trace", metavar="OUT.csv", help="write the telemetry as CSV")
    run.add_argument("--decimation-ticks", type=int, default=1, metavar="N",
                     help="one telemetry sample every N ticks (default 1)")
    run.add_argument("--clear-fault", action="store_true", help="clear a latched controller fault before running")
    run.set_defaults(handler=run_program)

    status = actions.add_parser("status", help="print the controller's identity and status",
                                description="Identify the controller (firmware version, protocol hash) and print its "
                                            "state, fault, queued commands, reference and measured lens position "
                                            "(in positions) and coil drive; --json gives the raw firmware fields.")
    _add_link_options(status)
    status.set_defaults(handler=show_status)

    dump = actions.add_parser("dump", help="print the frames a program is sent as, byte by byte and decoded",
                              description="Print the protocol frames that `device run` sends for PROGRAM.json (the "
                                          "move commands and the start with its exposure trigger), byte by byte "
                                          "and decoded, without opening any port.")
    dump.add_argument("program", metavar="PROGRAM.json", help="motion program file")
    dump.add_argument("--first-seq", type=int, default=3, metavar="N",
                      help="sequence number of the first command (default %(default)s: what `device run` uses on "
                           "a controller found idle, after identify, get_status and telemetry_enable)")
    dump.set_defaults(handler=dump_program)


def _load_program(path):
    from lensmotion.program import MotionProgram

    path = Path(path)
    return MotionProgram.load(path)


def _open(args):
    from lensmotion.device import Device

    if not args.ack_timeout_ms > 0:
        raise CliError("--ack-timeout-ms must be positive")
    return Device(args.port, baudrate=args.baudrate, ack_timeout_s=args.ack_timeout_ms / 1e3)


def run_program(args):
    """Handle ``lensmotion device run``."""
    from lensmotion.device import DeviceError

    program = _load_program(args.program)
    if args.decimation_ticks < 1:
        raise CliError("--decimation-ticks must be at least 1")
    trace = Path(args.trace) if args.trace else None
    if trace is not None and not (trace.parent if str(trace.parent) else Path(".")).is_dir():
        raise CliError(f"folder of --trace {trace} does not exist")
    try:
        with _open(args) as device:
            identity = device.connect()
            result = device.run_program(program, decimation_ticks=args.decimation_ticks,
                                        clear_fault=args.clear_fault)
    except DeviceError as error:
        raise CliError(str(error)) from error
    summary = result.summary()
    summary["identity"] = identity.to_dict()
    if trace is not None:
        result.save_trace(trace)
        summary["trace"] = str(trace)
    if args.json:
        print(json.dumps(summary))
    else:
        link = result.link
        rows = [
            ("program", result.program_name or "-"),
            ("result", "ok" if result.ok else "FAILED"),
            ("completed", "yes" if result.completed else "no"),
            ("faults", ", ".join(result.faults) or "none"),
            ("refused", ", ".join(f"{name}: {why}" for name, why in result.refusals) or "none"),
            ("commands sent", str(result.commands_sent)),
            ("telemetry", f"{len(result.telemetry)} samples, {result.telemetry.lost_samples} lost"),
            ("retransmissions", f"{result.retransmissions} ({link['ack_timeouts']} timeouts, {link['naks']} naks)"),
        ]
        if result.status is None:
            rows.append(("final state", "unknown (link lost)"))
        else:
            rows.append(("final state", f"{result.status['state']}, fault {result.status['fault']}"))
        if "link_error" in result.extra:
            rows.append(("link error", result.extra["link_error"]))
        if trace is not None:
            rows.append(("trace", str(trace)))
        print(format_rows(rows))
    return 0 if result.ok else 1


def status_rows(status):
    """The controller's status (``Device.status()``) as (name, text) rows in lens positions and plain words.

    Parameters
    ----------
    status : dict
        Fields of the ``status`` message, enums decoded (``--json`` prints them as they are, in firmware units).

    Returns
    -------
    list of (str, str)
    """
    from lensmotion import units

    reference = [units.fixed_to_positions(status[f"ref_{axis}_positions_q8"]) for axis in "xy"]
    return [
        ("state", status["state"]),
        ("fault", status["fault"]),
        ("queued commands", str(status["queue_depth"])),
        ("last program", "none since reset" if not status["program_start_tick"] else
         f"started on tick {status['program_start_tick']}, {status['program_moves']} moves run"),
        ("controller tick", f"{status['tick']} ({status['tick'] * units.TICK_S:.3f} s since reset)"),
        ("reference position", f"X {reference[0]:.2f}  Y {reference[1]:.2f} positions"),
        ("measured position", f"X {status['measured_x_positions']}  Y {status['measured_y_positions']} positions"),
        ("coil drive", f"X {status['drive_x_duty']:+d}  Y {status['drive_y_duty']:+d} (PWM duty counts)"),
        ("exposure trigger", "on" if status["trigger"] else "off"),
        ("telemetry dropped", f"{status['telemetry_dropped']} samples"),
    ]


def show_status(args):
    """Handle ``lensmotion device status``."""
    from lensmotion.device import DeviceError

    try:
        with _open(args) as device:
            identity = device.connect()
            status = device.status()
            link = device.link.stats.to_dict()
    except DeviceError as error:
        raise CliError(str(error)) from error
    if args.json:
        print(json.dumps({"identity": identity.to_dict(), "status": status, "link": link}))
        return 0
    rows = [(key, value) for key, value in identity.to_dict().items()]
    rows[1] = ("protocol_hash", f"{identity.protocol_hash:#010x}")
    rows += status_rows(status)
    print(format_rows(rows))
    return 0


def dump_program(args):
    """Handle ``lensmotion device dump``: the program's frames as ``protocol.dump`` prints them."""
    from lensmotion import protocol

    program = _load_program(args.program)
    if not 0 <= args.first_seq <= 255:
        raise CliError("--first-seq must be 0..255")
    messages = program.to_messages()
    protocol.check_program(messages)
    encoder = protocol.Encoder(args.first_seq)
    sys.stdout.write(protocol.dump(b"".join(encoder.encode(message) for message in messages)) + "\n")
    return 0
