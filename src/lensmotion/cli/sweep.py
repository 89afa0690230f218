"""`lensmotion sweep CONFIG`: run a parameter sweep of parabolic designs (local workers or Dask) and write its table and plots."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError
from lensmotion.cli.argtypes import seed

__all__ = ["register", "add_runner_arguments", "example_config"]


def add_runner_arguments(parser):
    """Add the ``--scheduler`` / ``--workers`` options shared by the commands that run many tasks."""
    group = parser.add_argument_group("where the tasks run")
    group.add_argument("--workers", type=int, metavar="N",
                       help="worker processes on this machine (default: all cores; 0: run in this process)")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="address of a running Dask scheduler, e.g. tcp://host:8786, instead of local workers "
                            "(needs the dask extra: pip install 'lensmotion[dask]')")


def example_config():
    """The text of the example sweep configuration shipped with the package (``lensmotion sweep --example``)."""
    import importlib.resources

    return (importlib.resources.files("lensmotion") / "data" / "sweep-example.toml").read_text(encoding="utf-8")


def _handle(args):
    from lensmotion.sweep import load_config, run_sweep
    from lensmotion.tasks import open_runner

    if args.example:
        if args.config is not None:
            raise CliError("--example prints the example configuration; give it without CONFIG")
        sys.stdout.write(example_config())
        return 0
    if args.config is None:
        raise CliError("a sweep configuration is needed: lensmotion sweep CONFIG (write one to start from with "
                       "`lensmotion sweep --example > sweep.toml`)")
    config = load_config(args.config)
    if args.seed is not None:
        from dataclasses import replace

        config = replace(config, seed=args.seed)
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    from lensmotion.atomic import staged_folder

    out_dir = Path(args.out)
    with open_runner(args.scheduler, args.workers) as runner, staged_folder(out_dir) as stage:
        rows, staged_files = run_sweep(config, stage.path, runner=runner, progress=not args.json)
        files = [stage.final(path) for path in staged_files]
    if args.json:
        print(json.dumps({"config": str(args.config), "out": str(out_dir), "rows": rows,
                          "files": [str(path) for path in files]}))
        return 0
    from lensmotion.cli.table import format_table

    columns = list(dict.fromkeys(key for row in rows for key in row if not key.endswith("_std")))
    print(format_table(columns, rows))
    print(f"wrote {', '.join(str(path) for path in files)}", file=sys.stderr)
    return 0


def register(subparsers):
    """Add the ``sweep`` sub-command."""
    parser = subparsers.add_parser(
        "sweep", help="run a parameter sweep (TOML/YAML grid) on local workers or Dask",
        description="Run a grid of parabolic lens-motion designs (exposure_s, displacement_positions, n_segments, "
                    "velocity_px_per_s or velocity_m_per_s, repeats, path ideal|hil) and record metrics (v_max, "
                    "psf_length, fitted_n, tracking_rms, repeatability_rmse, psnr_deblurred) as a CSV table "
                    "(Parquet too when pyarrow is installed) and one plot per metric. Results do not depend on "
                    "the number of workers.")
    parser.add_argument("config", nargs="?", metavar="CONFIG",
                        help="sweep configuration (.toml, or .yaml/.yml with the yaml extra)")
    parser.add_argument("--example", action="store_true",
                        help="print an example configuration to start from (lensmotion sweep --example > sweep.toml)")
    parser.add_argument("--out", default="sweep-out", help="output folder (default %(default)s)")
    parser.add_argument("--seed", type=seed, help="override the configuration's base seed (a whole number >= 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (rows and files) on stdout")
    add_runner_arguments(parser)
    parser.set_defaults(handler=_handle)
