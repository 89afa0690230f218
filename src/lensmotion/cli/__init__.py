"""The `lensmotion` command line: one sub-command module per concern, registered here."""

from __future__ import annotations

import argparse
import importlib
import re
import sys

#: Sub-command modules under lensmotion.cli; each defines ``register(subparsers)``.
_COMMAND_MODULES = ("demo", "design", "deblur", "simulate", "sweep", "reproduce", "emulate", "device", "shoot", "capture",
                    "calibrate")


class CliError(Exception):
    """A user-facing error: printed as one line and exit status 2, without a traceback."""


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
    and leaves no partial output (files are written atomically, output folders are staged).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args) or 0
    except BrokenPipeError:
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"lensmotion {args.command}: interrupted; nothing partial was written", file=sys.stderr)
        return 130
    except (CliError, ValueError, OSError) as error:
        print(f"lensmotion {args.command}: error: {with_option_names(str(error), parser, args)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
