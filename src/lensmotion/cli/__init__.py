"""The `lensmotion` command line: one sub-command module per concern, registered here."""

from __future__ import annotations

import argparse
import importlib
import sys

#: Sub-command modules under lensmotion.cli; each defines ``register(subparsers)``.
_COMMAND_MODULES = ("demo", "design", "deblur", "simulate", "sweep", "reproduce", "emulate", "device", "capture", "calibrate")


class CliError(Exception):
    """A user-facing error: printed as one line and exit status 2, without a traceback."""


def build_parser():
    """Build the argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(prog="lensmotion", description=__doc__)
    from lensmotion import __version__

    parser.add_argument("--version", action="version", version=f"lensmotion {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(f"lensmotion.cli.{name}").register(subparsers)
    return parser


def main(argv=None):
    """Entry point of the ``lensmotion`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args) or 0
    except BrokenPipeError:
        sys.stderr.close()
        return 0
    except (CliError, ValueError, OSError) as error:
        print(f"lensmotion {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
