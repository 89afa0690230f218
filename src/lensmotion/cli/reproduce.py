"""`lensmotion reproduce`: run the paper's experiments and write report.html, report.md and results.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lensmotion.cli import CliError, argtypes
from lensmotion.cli.design import add_optics_arguments, optics_from_args
from lensmotion.cli.sweep import add_runner_arguments

__all__ = ["register"]


def _handle(args):
    from lensmotion import __version__
    from lensmotion.atomic import staged_folder
    from lensmotion.reproduce.base import Context
    from lensmotion.reproduce.registry import resolve_names, run_experiments
    from lensmotion.reproduce.report import basis_counts, write_report
    from lensmotion.tasks import open_runner

    names = resolve_names(args.experiments)
    if args.seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    optics = optics_from_args(args)
    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise CliError(f"--out {out_dir} exists and is not a folder")
    with open_runner(args.scheduler, args.workers) as runner, staged_folder(out_dir) as stage:
        runner_text = "this process" if runner is None else runner.describe()
        context = Context(out_dir=stage.path, quick=args.quick, seed=args.seed, optics=optics, runner=runner,
                          progress=not args.json)

        def announce(name):
            if not args.json:
                print(f"reproduce: running {name}", file=sys.stderr)

        results = run_experiments(names, context, progress=announce)
        run_info = {"quick": args.quick, "seed": args.seed, "optics": optics.to_dict(), "runner": runner_text,
                    "version": __version__, "experiments": names}
        paths = {key: stage.final(path) for key, path in write_report(results, stage.path, run_info).items()}
    failed = [result.name for result in results if result.error]
    disagreements = [(c.experiment, c.quantity) for result in results for c in result.comparisons if not c.agrees]
    if args.json:
        print(json.dumps({"out": str(out_dir), "files": {key: str(path) for key, path in paths.items()},
                          "experiments": {r.name: {"comparisons": len(r.comparisons),
                                                   "agree": sum(c.agrees for c in r.comparisons),
                                                   "elapsed_s": r.elapsed_s, "error": r.error} for r in results},
                          "failed": failed, "by_basis": {basis: {"agree": agree, "compared": total}
                                                         for basis, (agree, total) in basis_counts(results).items()},
                          "disagreements": [{"experiment": e, "quantity": q} for e, q in disagreements]}))
    else:
        for result in results:
            status = "ERROR" if result.error else f"{sum(c.agrees for c in result.comparisons)}/{len(result.comparisons)} agree"
            print(f"{result.name:8s} {status:16s} {result.elapsed_s:7.1f} s  {result.title}")
            if result.error:
                print("         " + result.error.splitlines()[0])
        for experiment, quantity in disagreements:
            print(f"disagrees: {experiment}: {quantity}")
        print("agreeing by basis: " + ", ".join(f"{basis.replace('_', ' ')} {agree} of {total}"
                                                for basis, (agree, total) in basis_counts(results).items()))
        print(f"report: {paths['html']}  {paths['markdown']}  {paths['results']}")
    if failed:
        return 1
    if args.strict and disagreements:
        print(f"lensmotion reproduce: {len(disagreements)} comparison(s) disagree with the paper (--strict)",
              file=sys.stderr)
        return 1
    return 0


def register(subparsers):
    """Add the ``reproduce`` sub-command."""
    from lensmotion.reproduce.registry import EXPERIMENTS

    listing = "; ".join(f"{name}: {description}" for name, (_, description) in EXPERIMENTS.items())
    parser = subparsers.add_parser(
        "reproduce", help="reproduce the paper's experiments and write a report",
        description="Run the experiments of McCloskey et al. (ICCP 2011) and write report.html and report.md "
                    "(figures as PNG beside them) with a 'paper | lensmotion | agrees?' table per experiment, "
                    f"and results.json. Experiments: {listing}. Exit status 1 if an experiment could not run, or with "
                    "--strict if any comparison disagrees.")
    parser.add_argument("experiments", nargs="*", metavar="NAME", default=["all"],
                        help="experiments to run (default all)")
    parser.add_argument("--out", default="reproduce-out", help="report folder (default %(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help="reduced versions (fewer repetitions, smaller images) for tests and CI")
    parser.add_argument("--seed", type=argtypes.seed, default=2011, help="base seed of every random draw (default %(default)s)")
    parser.add_argument("--strict", action="store_true",
                        help="exit with status 1 when any comparison disagrees with the paper (by default such rows "
                             "are reported, and some disagree by design: see docs/reproduction.md)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (summary and files) on stdout")
    add_runner_arguments(parser)
    from lensmotion.reproduce.common import reproduction_optics

    add_optics_arguments(parser, reproduction_optics())
    parser.set_defaults(handler=_handle)
