"""The `lensmotion` command line: one sub-command module per concern, registered here."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import sys
import threading

#: Sub-command modules under lensmotion.cli; each defines ``register(subparsers)``.
_COMMAND_MODULES = ("demo", "design", "deblur", "simulate", "sweep", "reproduce", "emulate", "device", "shoot", "capture",
                    "calibrate", "deblur_joint")


class CliError(Exception):
    """A user-facing error: printed as one line and exit status 2, without a traceback."""


class Terminated(KeyboardInterrupt):
    """SIGTERM during a command, raised like Ctrl-C so that ``finally`` blocks and atomic writes clean up."""


@contextlib.contextmanager
def sigterm_raises_terminated():
    """While the block runs, SIGTERM raises :class:`Terminated` in this process instead of killing it.

    Only the main thread can install signal handlers; elsewhere the block runs unchanged. A child forked
    inside the block (which inherits the handler) is terminated by SIGTERM as usual.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    owner = os.getpid()

    def terminate(signum, frame):
        if os.getpid() != owner:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def build_parser():
    """Build the argument parser with every sub-command registered."""
    from lensmotion import __version__, units

    parser = argparse.ArgumentParser(
        prog="lensmotion",
        description="Programmable lens motion for computational photography: design image-stabiliser motion "
                    "(motion-invariant parabolas, custom blur), run it on the lens controller or its simulation, "
                    "simulate, calibrate and deblur captures, and reproduce McCloskey et al., ICCP 2011. "
                    "`lensmotion COMMAND --help` describes each command.",
        epilog=f"{units.POSITIONS_EXPLAINED} Times are in seconds (-s), velocities in px/s or m/s as the option "
               "names say. Start with `lensmotion demo`.")

    parser.add_argument("--version", action="version", version=f"lensmotion {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(f"lensmotion.cli.{name}").register(subparsers)
    return parser


def _chosen_parsers(parser, args):
    """The parser and the sub-command parsers that ``args`` went through, outermost first."""
    chain = [parser]
    while True:
        subparsers = [action for action in chain[-1]._actions if isinstance(action, argparse._SubParsersAction)]
        if not subparsers:
            return chain
        choice = getattr(args, subparsers[0].dest, None)
        if choice not in subparsers[0].choices:
            return chain
        chain.append(subparsers[0].choices[choice])


def with_option_names(message, parser, args):
    """``message`` with the API parameter names it mentions replaced by the command's options that set them.

    ``exposure_s must be positive`` reads ``--exposure-s must be positive`` in ``lensmotion design``. Only names
    with an underscore are replaced, and only those an option of the running command sets.

    Parameters
    ----------
    message : str
    parser : argparse.ArgumentParser
        The top-level parser.
    args : argparse.Namespace
        The parsed arguments (they say which sub-commands ran).

    Returns
    -------
    str
    """
    names = {}
    for chosen in _chosen_parsers(parser, args):
        for action in chosen._actions:
            long_options = [option for option in action.option_strings if option.startswith("--")]
            if long_options and "_" in action.dest:
                names[action.dest] = max(long_options, key=len)
    if not names:
        return message
    pattern = re.compile(r"(?<![\w.-])(" + "|".join(sorted(map(re.escape, names), key=len, reverse=True)) + r")(?![\w])")
    return pattern.sub(lambda match: names[match.group(1)], message)


def main(argv=None):
    """Entry point of the ``lensmotion`` console script.

    Errors the user can fix print one line and exit with status 2; Ctrl-C prints one line and exits with 130,
    SIGTERM likewise with 143, and neither leaves partial output (files are written atomically, output folders
    are staged, and SIGTERM is raised as :class:`Terminated` so that their cleanup runs).
    """
    command = "lensmotion"
    try:
        with sigterm_raises_terminated():
            parser = build_parser()
            args = parser.parse_args(argv)
            command = f"lensmotion {args.command}"
            try:
                return args.handler(args) or 0
            except BrokenPipeError:
                sys.stderr.close()
                return 0
            except (CliError, ValueError, OSError) as error:
                print(f"{command}: error: {with_option_names(str(error), parser, args)}", file=sys.stderr)
                return 2
    except Terminated:
        print(f"{command}: terminated; nothing partial was written", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"{command}: interrupted; nothing partial was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
