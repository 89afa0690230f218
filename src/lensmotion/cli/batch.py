"""Batches on the command line: ``deblur IN... --out-dir DIR`` and ``calibrate --pairs LIST``, with a manifest."""

from __future__ import annotations

import contextlib
import json
import sys

from lensmotion.cli import CliError

#: Exit statuses above this mean a signal to shells; the count of failed items is capped below it.
_MAX_FAILURE_STATUS = 125


def _largest_shape(inputs):
    """The largest (rows, cols) among the inputs' headers (an unreadable header counts as nothing)."""
    from lensmotion.image_io import read_image_shape

    largest = (1, 1)
    for path in inputs:
        try:
            shape = read_image_shape(path)
        except (OSError, ValueError):
            continue
        if shape[0] * shape[1] > largest[0] * largest[1]:
            largest = shape
    return largest


def _check_runner_options(args):
    """Refuse ``--workers`` below 1, and ``--workers`` with ``--scheduler``."""
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise CliError("--workers and --scheduler exclude each other: the scheduler's cluster has its own workers")


def _where(args, todo_count, image_paths, buffers_per_item):
    """``(workers, words)``: the local pool's size and why, or the scheduler."""
    from lensmotion import batch

    if args.scheduler is not None:
        return None, f"Dask scheduler {args.scheduler}"
    workers, why = batch.worker_count(todo_count, _largest_shape(image_paths), args.workers,
                                      buffers_per_item=buffers_per_item)
    return workers, f"{workers} worker process{'es' if workers != 1 else ''} ({why})"


def _run(args, workers, function, params, command, unit, record):
    """Run ``function`` over ``params`` on the chosen runner with a progress bar, ``record`` taking each result."""
    from lensmotion import tasks

    with tasks.open_runner(args.scheduler, None if args.scheduler else (0 if workers == 1 else workers)) as runner:
        tasks.run_tasks(function, params, runner=runner, progress=sys.stderr.isatty(), description=command,
                        on_result=record, unit=unit)


@contextlib.contextmanager
def _holding(manifest_path):
    """The batch's lock on its manifest (:func:`lensmotion.batch.exclusive_batch`), refused as a CLI error."""
    from lensmotion.batch import BatchBusyError, exclusive_batch

    try:
        with exclusive_batch(manifest_path):
            yield
    except BatchBusyError as error:
        raise CliError(str(error)) from None


def _finish(command, manifest, items, describe):
    """Print the totals and each failure's message; return the exit status (items failed, capped)."""
    entries = [manifest.entry(item) for item in items]
    statuses = [entry["status"] for entry in entries]
    failures = [(item, entry) for item, entry in zip(items, entries) if entry["status"] == "failed"]
    print(f"{command}: {statuses.count('done')} done, {statuses.count('skipped')} skipped, {len(failures)} failed "
          f"(manifest {manifest.path})", file=sys.stderr)
    for item, entry in failures:
        print(f"{command}: {describe(item)}: {entry['error']}", file=sys.stderr)
    return min(len(failures), _MAX_FAILURE_STATUS)


def run_deblur_batch(args):
    """Plan, skip the complete items, run the rest with a progress bar, keep the manifest; exit = items failed."""
    from lensmotion import batch

    _check_runner_options(args)
    if args.out_dir.exists() and not args.out_dir.is_dir():
        raise CliError(f"--out-dir {args.out_dir} is not a folder")
    if not args.out_dir.exists() and not args.out_dir.parent.is_dir():
        raise CliError(f"--out-dir {args.out_dir}: the folder {args.out_dir.parent} does not exist")
    try:
        inputs = batch.collect_inputs(args.input)
        items = batch.plan(inputs, args.out_dir, args.dtype or "float32")
    except ValueError as error:
        raise CliError(str(error)) from None
    args.out_dir.mkdir(exist_ok=True)
    with _holding(args.out_dir / batch.MANIFEST_NAME):
        return _deblur_batch(args, items)


def _deblur_batch(args, items):
    """The deblur batch proper, with the folder's lock held."""
    from lensmotion import batch, tasks
    from lensmotion.cli.deblur import item_options

    manifest = batch.Manifest(args.out_dir / batch.MANIFEST_NAME, "deblur")
    todo = []
    for item in items:
        if not args.force and batch.is_complete(item):
            manifest.set(item, "skipped")
        else:
            manifest.set(item, "pending")
            todo.append(item)
    manifest.write()
    if args.threads is None:
        args.threads = 1
    options = item_options(args)
    params = [{"input": str(item.input), "output": str(item.output), "options": options} for item in todo]
    workers, where = _where(args, len(todo), [item.input for item in todo], batch.RL_BUFFERS_PER_ITEM)
    print(f"deblur: {len(items)} inputs, {len(items) - len(todo)} complete and skipped, {len(todo)} to do on "
          f"{where}; manifest {manifest.path}", file=sys.stderr)

    def record(index, result):
        fields = {key: result.get(key) for key in batch.DEBLUR_FIELDS}
        with tasks.deferred_interrupts():
            manifest.set(todo[index], result["status"], **fields)
            manifest.write()

    if todo:
        try:
            _run(args, workers, batch.deblur_item, params, "deblur", "image", record)
        except tasks.SchedulerUnreachableError as error:
            raise CliError(str(error)) from None
        finally:
            manifest.settle(todo)
            manifest.write()
    return _finish("deblur", manifest, items, lambda item: item.input)


#: The result fields of a calibration manifest's entries.
CALIBRATE_FIELDS = ("calibration", "n_px", "shift_px", "r_squared", "problems", "warnings", "time_s", "error")


def _pair_record(manifest, item, result, args):
    """Store a worker's fit (this process is the database's one writer) and record the item in the manifest."""
    from lensmotion.cli.calibrate import POOR_FIT_ADVICE, store_fit
    from lensmotion.pairs import stored_figures

    status = result["status"]
    if status == "skipped":
        manifest.set(item, "skipped", calibration=result["calibration"], **result["figures"])
        return
    if status == "failed":
        manifest.set(item, "failed", time_s=result["time_s"], error=result["error"])
        return
    fit = result["fit"]
    figures = {**stored_figures(fit.result), "warnings": list(fit.warnings), "time_s": result["time_s"]}
    if fit.problems and not args.accept_poor_fit:
        manifest.set(item, "failed", **figures,
                     error=f"poor fit ({'; '.join(fit.problems)}); nothing stored: {POOR_FIT_ADVICE}")
        return
    calibration = None
    if not args.no_store:
        try:
            calibration, _ = store_fit(args.db, fit)
        except CliError as error:
            manifest.set(item, "failed", **figures, error=str(error))
            return
    manifest.set(item, "done", calibration=calibration, **figures)


def run_calibrate_batch(args):
    """``calibrate --pairs LIST``: fit every pair on workers, store the fits here, keep the manifest.

    Returns
    -------
    int
        The number of pairs that failed (a poor fit without ``--accept-poor-fit`` among them), at most 125.
    """
    from lensmotion import pairs
    from lensmotion.cli.calibrate import parse_n_range

    _check_runner_options(args)
    if args.key_from is not None and not args.key_from.is_file():
        raise CliError(f"--key-from {args.key_from}: no such file")
    try:
        items = pairs.collect_pairs(args.pairs)
    except pairs.PairListError as error:
        raise CliError(str(error)) from None
    manifest_path = args.manifest or pairs.default_manifest_path(args.pairs)
    if not manifest_path.parent.is_dir():
        raise CliError(f"--manifest {manifest_path}: the folder {manifest_path.parent} does not exist")
    n_range = parse_n_range(args.n_range)
    with _holding(manifest_path):
        return _calibrate_batch(args, items, manifest_path, n_range)


def _calibrate_batch(args, items, manifest_path, n_range):
    """The calibration batch proper, with the manifest's lock held."""
    from lensmotion import pairs, tasks
    from lensmotion.batch import Manifest

    manifest = Manifest(manifest_path, "calibrate", key_field="capture", fields=CALIBRATE_FIELDS)
    for item in items:
        manifest.set(item, "pending")
    manifest.write()
    db_path = None if args.db is None else str(args.db)
    params = []
    for item in items:
        key_from = item.key_from or args.key_from
        params.append({"reference": str(item.reference), "capture": str(item.capture), "axis": item.axis or args.axis,
                       "method": args.method, "n_range": n_range, "max_shift_px": args.max_shift_px,
                       "key_from": None if key_from is None else str(key_from), "raw": args.raw,
                       "store": not args.no_store, "db": db_path, "force": args.force})
    workers, where = _where(args, len(items), [item.capture for item in items], pairs.BUFFERS_PER_ITEM)
    print(f"calibrate: {len(items)} pairs from {args.pairs} on {where}; manifest {manifest.path}", file=sys.stderr)

    def record(index, result):
        with tasks.deferred_interrupts():  # a fit stored is a fit recorded
            _pair_record(manifest, items[index], result, args)
            manifest.write()

    try:
        _run(args, workers, pairs.calibrate_item, params, "calibrate", "pair", record)
    except tasks.SchedulerUnreachableError as error:
        raise CliError(str(error)) from None
    finally:
        manifest.write()
    if args.json:
        print(json.dumps({"manifest": str(manifest.path),
                          "items": [manifest.entry(item) for item in items]}))
    return _finish("calibrate", manifest, items, lambda item: f"{item.capture} ({item.where})")
