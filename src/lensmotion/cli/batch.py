"""``lensmotion deblur IN... --out-dir DIR``: a batch of deblurs with a manifest, resumable, local or on Dask."""

from __future__ import annotations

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


def run_deblur_batch(args):
    """Plan, skip the complete items, run the rest with a progress bar, keep the manifest; exit = items failed."""
    from lensmotion import batch, tasks
    from lensmotion.cli.deblur import item_options

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise CliError("--workers and --scheduler exclude each other: the scheduler's cluster has its own workers")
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
    if args.scheduler is None:
        workers, why = batch.worker_count(len(todo), _largest_shape([item.input for item in todo]), args.workers)
        where = f"{workers} worker process{'es' if workers != 1 else ''} ({why})"
    else:
        workers, where = None, f"Dask scheduler {args.scheduler}"
    print(f"deblur: {len(items)} inputs, {len(items) - len(todo)} complete and skipped, {len(todo)} to do on "
          f"{where}; manifest {manifest.path}", file=sys.stderr)

    def record(index, result):
        item = todo[index]
        fields = {key: result.get(key) for key in ("calibration", "iterations", "time_s", "error")}
        manifest.set(item, result["status"], **fields)
        manifest.write()

    if todo:
        try:
            with tasks.open_runner(args.scheduler, None if args.scheduler else (0 if workers == 1 else workers)) \
                    as runner:
                tasks.run_tasks(batch.deblur_item, params, runner=runner, progress=sys.stderr.isatty(),
                                description="deblur", on_result=record, unit="image")
        except tasks.SchedulerUnreachableError as error:
            raise CliError(str(error)) from None
        finally:
            manifest.settle(todo)
            manifest.write()
    counts = manifest.counts()
    failed = sum(1 for item in items if manifest.entries[str(item.input.resolve())]["status"] == "failed")
    print(f"deblur: {counts.get('done', 0)} done, {counts.get('skipped', 0)} skipped, {failed} failed "
          f"(manifest {manifest.path})", file=sys.stderr)
    for item in items:
        entry = manifest.entries[str(item.input.resolve())]
        if entry["status"] == "failed":
            print(f"deblur: {item.input}: {entry['error']}", file=sys.stderr)
    return min(failed, _MAX_FAILURE_STATUS)
