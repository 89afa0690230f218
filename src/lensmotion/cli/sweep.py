"""`lensmotion sweep CONFIG`: run a parameter sweep of parabolic designs on Dask and write its table and plots."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli.argtypes import seed

__all__ = ["register", "add_dask_arguments"]


def add_dask_arguments(parser):
    """Add the ``--scheduler`` / ``--workers`` options shared by the commands that run on Dask."""
    group = parser.add_argument_group("dask")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="address of a running Dask scheduler (default: start a local cluster)")
    group.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: all cores; 0: no Dask, run here)")


def _handle(args):
    from lensmotion.sweep import dask_client, load_config, run_sweep

    config = load_config(args.config)
    if args.seed is not None:
        from dataclasses import replace

        config = replace(config, seed=args.seed)
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    out_dir = Path(args.out)
    with dask_client(args.scheduler, args.workers) as client:
        rows, files = run_sweep(config, out_dir, client=client, progress=not args.json)
    if args.json:
        print(json.dumps({"config": str(args.config), "out": str(out_dir), "rows": rows,
                          "files": [str(path) for path in files]}))
        return 0
    columns = list(dict.fromkeys(key for row in rows for key in row if not key.endswith("_std")))
    print("  ".join(columns))
    for row in rows:
        print("  ".join(f"{row[key]:.5g}" if isinstance(row.get(key), float) else str(row.get(key, ""))
                        for key in columns))
    print(f"wrote {', '.join(str(path) for path in files)}", file=sys.stderr)
    return 0


def register(subparsers):
    """Add the ``sweep`` sub-command."""
    parser = subparsers.add_parser(
        "sweep", help="run a parameter sweep (TOML/YAML grid) on Dask",
        description="Run a grid of parabolic lens-motion designs (exposure_s, displacement_positions, n_segments, "
                    "velocity_px_per_s or velocity_m_per_s, repeats, path ideal|hil) and record metrics (v_max, "
                    "psf_length, fitted_n, tracking_rms, repeatability_rmse, psnr_deblurred) as a CSV table "
                    "(Parquet too when pyarrow is installed) and one plot per metric. Results do not depend on "
                    "the number of workers.")
    parser.add_argument("config", help="sweep configuration (.toml, .yaml or .yml); see examples/sweep.toml")
    parser.add_argument("--out", default="sweep-out", help="output folder (default %(default)s)")
    parser.add_argument("--seed", type=seed, help="override the configuration's base seed (a whole number >= 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (rows and files) on stdout")
    add_dask_arguments(parser)
    parser.set_defaults(handler=_handle)
