"""`lensmotion device run|status|dump|store|stored|arm|watch`: a lens controller over a serial port."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError
from lensmotion.cli.table import format_rows
from lensmotion.link import DEFAULT_BAUDRATE

__all__ = ["register", "run_program", "show_status", "status_rows", "dump_program", "store_program", "show_stored",
           "stored_rows", "arm", "watch"]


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

    store = actions.add_parser(
        "store", help="write a program into the controller's store, to run on its trigger input with no host",
        description="Write PROGRAM.json into the controller's non-volatile store (flash) with its CRC-32, check "
                    "what the controller wrote, and arm it: the controller runs the move to the start and the "
                    "settling, then waits; an edge at its trigger input (the camera's hot shoe or "
                    "exposure-active output) starts the exposure's moves on the tick that sees it, again after "
                    "every run, also after a power cycle (unless --no-arm-at-boot). docs/rig.md has the wiring.")
    store.add_argument("program", metavar="PROGRAM.json", help="motion program file; a move must end on its "
                                                                "exposure start (the designers' programs do)")
    _add_link_options(store)
    store.add_argument("--edge", choices=("falling", "rising"), default="falling",
                       help="the input edge that starts the program (default falling: a hot shoe's X-sync contact "
                            "closing to ground)")
    store.add_argument("--input-delay-ms", type=int, default=0, metavar="MS",
                       help="delay from the edge to the exposure's first move, whole ms (default 0)")
    store.add_argument("--no-arm-at-boot", action="store_true", help="do not arm the program at power-on")
    store.add_argument("--no-arm", action="store_true", help="store only; arm later with `device arm`")
    store.set_defaults(handler=store_program)

    stored = actions.add_parser("stored", help="print what the controller's program store holds",
                                description="Print the stored program's moves, CRC-32, trigger-input settings, "
                                            "whether it is armed and how many runs the trigger input started.")
    _add_link_options(stored)
    stored.set_defaults(handler=show_stored)

    arm_parser = actions.add_parser("arm", help="arm (or with --off disarm) the stored program",
                                    description="Arm the stored program for the trigger input, or disarm it (--off).")
    _add_link_options(arm_parser)
    arm_parser.add_argument("--off", action="store_true", help="disarm")
    arm_parser.set_defaults(handler=arm)

    watch_parser = actions.add_parser(
        "watch", help="wait for the armed stored program to run on its trigger input, record its telemetry",
        description="Stream the controller's telemetry until the armed stored PROGRAM.json has been started by "
                    "its trigger input and has ended (or --timeout-s passes), and report it like `device run`.")
    watch_parser.add_argument("program", metavar="PROGRAM.json", help="the stored program's file")
    _add_link_options(watch_parser)
    watch_parser.add_argument("--timeout-s", type=float, default=30.0, metavar="S",
                              help="longest wait for the edge and the run (default %(default)s)")
    watch_parser.add_argument("--trace", metavar="OUT.csv", help="write the telemetry as CSV")
    watch_parser.set_defaults(handler=watch)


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
    trace = _checked_trace(args.trace)
    try:
        with _open(args) as device:
            identity = device.connect()
            result = device.run_program(program, decimation_ticks=args.decimation_ticks,
                                        clear_fault=args.clear_fault)
    except DeviceError as error:
        raise CliError(str(error)) from error
    return _report_run(args, identity, result, trace)


def _checked_trace(path):
    trace = Path(path) if path else None
    if trace is not None and not (trace.parent if str(trace.parent) else Path(".")).is_dir():
        raise CliError(f"folder of --trace {trace} does not exist")
    return trace


def _report_run(args, identity, result, trace):
    """Print a RunResult as a table or JSON, write its trace; the exit status."""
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
            ("started by", "the trigger input" if result.extra.get("start") == "trigger_input" else "the host"),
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


def stored_rows(info):
    """What ``Device.stored()`` returned, as (name, text) rows.

    Parameters
    ----------
    info : dict

    Returns
    -------
    list of (str, str)
    """
    from lensmotion import units

    if not info["valid"]:
        return [("stored program", "none (erased, or an upload that did not commit)"),
                ("store size", f"{info['capacity_moves']} moves")]
    return [
        ("stored program", f"{info['moves']} moves ({info['preamble_moves']} run on arming)"),
        ("crc32", f"{info['crc32']:#010x}"),
        ("started by", f"{info['input_edge']} edge at the trigger input, "
                       f"{units.ticks_to_seconds(info['input_delay_ticks']) * 1e3:g} ms delay"),
        ("trigger output", f"from {info['trigger_delay_ticks']} ticks after the edge for {info['trigger_ticks']} "
                           "ticks"),
        ("armed", "yes" if info["armed"] else "no"),
        ("armed at power-on", "yes" if info["arm_at_boot"] else "no"),
        ("runs since power-on", f"{info['runs']} ({info['edges_ignored']} edges ignored: not ready)"),
        ("store size", f"{info['capacity_moves']} moves"),
    ]


def _print_stored(args, info):
    if args.json:
        print(json.dumps(info))
    else:
        print(format_rows(stored_rows(info)))


def store_program(args):
    """Handle ``lensmotion device store``."""
    from tqdm import tqdm

    from lensmotion.device import DeviceError

    program = _load_program(args.program)
    if args.input_delay_ms < 0:
        raise CliError("--input-delay-ms must not be negative")
    moves = len(program.to_messages()) - 1
    try:
        with _open(args) as device, tqdm(total=moves, desc="store", unit="move", file=sys.stderr,
                                         disable=args.json or None, leave=False) as bar:
            device.connect()
            info = device.store_program(program, input_edge=args.edge, input_delay_s=args.input_delay_ms / 1e3,
                                        arm_at_boot=not args.no_arm_at_boot, arm=not args.no_arm,
                                        progress=lambda written: bar.update(written - bar.n))
    except DeviceError as error:
        raise CliError(str(error)) from error
    _print_stored(args, info)
    return 0


def show_stored(args):
    """Handle ``lensmotion device stored``."""
    from lensmotion.device import DeviceError

    try:
        with _open(args) as device:
            device.connect()
            info = device.stored()
    except DeviceError as error:
        raise CliError(str(error)) from error
    _print_stored(args, info)
    return 0


def arm(args):
    """Handle ``lensmotion device arm``."""
    from lensmotion.device import DeviceError

    try:
        with _open(args) as device:
            device.connect()
            info = device.arm_stored(not args.off)
    except DeviceError as error:
        raise CliError(str(error)) from error
    _print_stored(args, info)
    return 0


def watch(args):
    """Handle ``lensmotion device watch``."""
    from lensmotion.device import DeviceError

    program = _load_program(args.program)
    trace = _checked_trace(args.trace)
    if not args.timeout_s > 0:
        raise CliError("--timeout-s must be positive")
    try:
        with _open(args) as device:
            identity = device.connect()
            if not device.stored()["armed"]:
                raise CliError("no stored program is armed: `lensmotion device store` (or `device arm`) first")
            result = device.watch_stored_run(program, timeout_s=args.timeout_s)
    except DeviceError as error:
        raise CliError(str(error)) from error
    return _report_run(args, identity, result, trace)
