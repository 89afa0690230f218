"""Batches of captures: many inputs into one output folder, a manifest written as items finish, resumable.

``lensmotion deblur IN... --out-dir DIR`` plans one item per input (:func:`plan`), skips items whose output is
complete and newer than the input (:func:`is_complete`), runs the rest on local worker processes or a Dask
scheduler through :mod:`lensmotion.tasks` (each item is the single-input ``deblur`` in the worker, so files,
sidecars and errors are exactly those of one run), and rewrites ``DIR/manifest.json`` atomically after every item
(:class:`Manifest`). A failing item is recorded with its message and the others go on.
"""

from __future__ import annotations

import contextlib
import datetime
import glob
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["IMAGE_SUFFIXES", "MANIFEST_NAME", "DEBLUR_FIELDS", "STATUSES", "BatchItem", "Manifest", "BatchBusyError",
           "exclusive_batch", "collect_inputs", "is_complete", "plan",
           "deblur_item", "worker_count", "available_memory_bytes", "bytes_per_item"]

#: File name suffixes taken from a folder given as input.
IMAGE_SUFFIXES = (".tif", ".tiff", ".png")
#: The manifest's name in the output folder.
MANIFEST_NAME = "manifest.json"
#: Image-sized float32 buffers one Richardson-Lucy item holds at its peak (input, padded data, estimate, ratio or
#: FFT block, 1 / H^T 1, output; docs/deblurring.md measures 2.4-4 of the grid's), with a margin.
RL_BUFFERS_PER_ITEM = 6
#: Memory kept free for the rest of the machine when choosing the worker count.
RESERVED_BYTES = 1 << 30
#: A batch of fewer pixels than this in all (items times the largest input's pixels, about one sensor frame) runs
#: in this process when the worker count is chosen: a worker process is a fresh interpreter importing numpy, SciPy
#: and lensmotion (1.5-3.7 s on the 2-core development machine), more than such a batch's whole work
#: (docs/batches.md).
IN_PROCESS_PIXELS = 16_000_000


@dataclass(frozen=True)
class BatchItem:
    """One input and the output it is written to."""

    input: Path
    output: Path

    def identity(self):
        """The manifest's identity fields of this item: the absolute input and output paths."""
        return {"input": str(self.input.resolve()), "output": str(self.output.resolve())}


def collect_inputs(specs):
    """Expand files, glob patterns and folders into a sorted list of distinct input files.

    Parameters
    ----------
    specs : sequence of str or Path
        Files, patterns (``captures/*.tif``; expanded here, so they may be quoted) or folders (their ``.tif``,
        ``.tiff`` and ``.png`` files, not recursive).

    Returns
    -------
    list of Path

    Raises
    ------
    ValueError
        If a spec matches nothing, or nothing at all is found.
    """
    found = []
    for spec in specs:
        path = Path(spec)
        if path.is_dir():
            matches = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not matches:
                raise ValueError(f"folder {path} holds no {', '.join(IMAGE_SUFFIXES)} images")
        elif path.is_file():
            matches = [path]
        elif glob.has_magic(str(spec)):
            matches = sorted(Path(p) for p in glob.glob(str(spec)) if Path(p).is_file())
            if not matches:
                raise ValueError(f"no file matches {spec}")
        else:
            raise ValueError(f"no such input: {spec}")
        found.extend(matches)
    distinct = []
    seen = set()
    for path in found:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            distinct.append(path)
    if not distinct:
        raise ValueError("no inputs")
    return distinct


def plan(inputs, out_dir, dtype):
    """One :class:`BatchItem` per input: ``out_dir/<input stem><suffix>``.

    The suffix is the input's where the output dtype fits it (PNG holds uint8/uint16 only), else ``.tif``.

    Parameters
    ----------
    inputs : sequence of Path
    out_dir : Path
    dtype : str
        Output dtype (``float32``, ``uint16``, ``uint8``).

    Raises
    ------
    ValueError
        If two inputs would be written to the same output, or an output would overwrite its input.
    """
    items = []
    by_output = {}
    for path in inputs:
        suffix = path.suffix.lower()
        if suffix == ".png" and dtype == "float32":
            suffix = ".tif"
        output = Path(out_dir) / (path.stem + suffix)
        if output.resolve() == path.resolve():
            raise ValueError(f"{path} would be overwritten by its own output; choose another --out-dir")
        if output in by_output:
            raise ValueError(f"{by_output[output]} and {path} would both be written to {output}; rename one or "
                             "deblur them into different folders")
        by_output[output] = path
        items.append(BatchItem(path, output))
    return items


def is_complete(item):
    """Whether ``item.output`` is a finished deblur of ``item.input``: written with its sidecar, and newer.

    Outputs and sidecars are written atomically (sidecar first, then the image), so an output whose sidecar records
    a ``deblur`` of this very input, and which is not older than the input, is complete.

    Parameters
    ----------
    item : BatchItem

    Returns
    -------
    bool
    """
    output, sidecar = item.output, item.output.with_name(item.output.name + ".json")
    if not (output.is_file() and sidecar.is_file()):
        return False
    try:
        recorded = json.loads(sidecar.read_text()).get("deblur", {}).get("input")
    except (OSError, ValueError, AttributeError):
        return False
    return recorded == str(item.input.resolve()) and output.stat().st_mtime >= item.input.stat().st_mtime


def available_memory_bytes():
    """``MemAvailable`` of /proc/meminfo (bytes), or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def bytes_per_item(shape, buffers_per_item=RL_BUFFERS_PER_ITEM):
    """Peak memory of one item of ``shape`` (rows, cols) that holds ``buffers_per_item`` float32 images (bytes)."""
    rows, cols = shape
    return buffers_per_item * 4 * rows * cols


def worker_count(items, largest_shape, requested=None, *, memory_bytes=None, cpus=None,
                 buffers_per_item=RL_BUFFERS_PER_ITEM):
    """How many worker processes to run, and why.

    Parameters
    ----------
    items : int
        Items to run.
    largest_shape : (int, int)
        Shape of the largest input.
    requested : int, optional
        ``--workers``; None chooses: all cores, as many as the memory holds, no more than the items, and one
        (this process) for a batch of under :data:`IN_PROCESS_PIXELS` in all.
    memory_bytes, cpus : int, optional
        Available memory and cores (default: read from the machine).
    buffers_per_item : int, optional
        Image-sized float32 buffers one item holds at its peak (default :data:`RL_BUFFERS_PER_ITEM`, a deblur).

    Returns
    -------
    (int, str)
    """
    cpus = cpus or os.cpu_count() or 1
    if requested is not None:
        return requested, f"{requested} asked for"
    memory = available_memory_bytes() if memory_bytes is None else memory_bytes
    per_item = bytes_per_item(largest_shape, buffers_per_item)
    count = min(cpus, max(1, items))
    reason = f"{cpus} cores"
    if memory is not None:
        fits = max(1, (memory - RESERVED_BYTES) // per_item)
        if fits < count:
            count = int(fits)
            reason = (f"{memory / 2**30:.1f} GiB available holds {fits} items of {per_item / 2**20:.0f} MiB "
                      f"({largest_shape[0]}x{largest_shape[1]}, {buffers_per_item} float32 buffers each)")
    if items <= count and items < cpus:
        count, reason = max(1, items), f"{items} item{'s' if items != 1 else ''}"
    total_pixels = max(1, items) * largest_shape[0] * largest_shape[1]
    if count > 1 and total_pixels < IN_PROCESS_PIXELS:
        count = 1
        reason = (f"{items} items of at most {largest_shape[0]}x{largest_shape[1]}: {total_pixels / 1e6:.1f} Mpixel "
                  f"in all, less work than starting worker processes")
    return max(1, count), reason


#: The result fields of a deblur manifest's entries.
DEBLUR_FIELDS = ("calibration", "iterations", "time_s", "error")
#: Statuses of manifest entries.
STATUSES = ("done", "skipped", "failed", "pending")


class BatchBusyError(RuntimeError):
    """Another batch holds the manifest: two batches must not write one manifest (or one output folder) at once."""


@contextlib.contextmanager
def exclusive_batch(manifest_path):
    """Hold an exclusive lock on ``<manifest>.lock`` while a batch runs (released when the process ends, too).

    Parameters
    ----------
    manifest_path : pathlib.Path
        The batch's manifest; its folder must exist.

    Raises
    ------
    BatchBusyError
        When another process holds the lock, naming it (its pid, where it wrote one).
    """
    import fcntl

    lock_path = Path(manifest_path).with_name(Path(manifest_path).name + ".lock")
    handle = open(lock_path, "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise BatchBusyError(f"{manifest_path} is in use by another batch ({holder}); wait for it to finish, or "
                                 "write this batch elsewhere") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}")
        handle.flush()
        yield
    finally:
        handle.close()


class Manifest:
    """A batch's record, ``manifest.json``: one entry per item, rewritten atomically after every change.

    Format: ``{"version": 1, "command": ..., "updated": ISO time, "items": [entry, ...]}``. An entry holds the
    item's identity (a deblur's ``input`` and ``output``; a calibration's ``reference`` and ``capture``), its
    ``status`` (``done``, ``skipped``: complete before this run, ``failed``, ``pending``: not reached) and the
    command's result fields (``error`` among them). Entries of earlier runs for items not in this one are kept.

    Parameters
    ----------
    path : pathlib.Path
        The manifest file (read when it exists; a damaged one is started afresh).
    command : str
        The batch's command (``deblur``, ``calibrate``).
    key_field : str, optional
        The identity field that tells entries apart (default ``input``).
    fields : sequence of str, optional
        The result fields of an entry (default :data:`DEBLUR_FIELDS`).
    """

    def __init__(self, path, command, *, key_field="input", fields=DEBLUR_FIELDS):
        self.path = Path(path)
        self.command = command
        self.key_field = key_field
        self.fields = tuple(fields)
        self.entries = {}
        if self.path.is_file():
            try:
                previous = json.loads(self.path.read_text())
                for entry in previous.get("items", []):
                    self.entries[entry[key_field]] = entry
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                self.entries = {}

    def entry(self, item):
        """The entry of ``item``, or None."""
        return self.entries.get(item.identity()[self.key_field])

    def set(self, item, status, **values):
        """Record what happened to one item.

        Parameters
        ----------
        item : BatchItem or lensmotion.pairs.PairItem
            Anything with ``identity()``.
        status : {'done', 'skipped', 'failed', 'pending'}
        **values
            The item's result fields (of :attr:`fields`; for a deblur ``calibration``, ``iterations``, ``time_s``,
            ``error``); those left out are null.

        Notes
        -----
        A ``skipped`` item keeps the fields the run that completed it recorded, where not given here.
        """
        if status not in STATUSES:
            raise ValueError(f"unknown item status {status!r}")
        unknown = sorted(set(values) - set(self.fields))
        if unknown:
            raise ValueError(f"unknown manifest field{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; an "
                             f"entry holds {', '.join(self.fields)}")
        identity = item.identity()
        entry = {**identity, "status": status, **{name: values.get(name) for name in self.fields}}
        previous = self.entries.get(identity[self.key_field])
        if status == "skipped" and previous is not None and previous.get("status") in ("done", "skipped"):
            entry.update({name: previous.get(name) for name in self.fields if values.get(name) is None})
        self.entries[identity[self.key_field]] = entry

    def settle(self, items):
        """Mark ``pending`` items whose output is complete as ``done``, from their sidecars.

        After an interruption the worker processes finish the items they hold (they ignore Ctrl-C, so that no file
        is left half-written) while nobody listens for their results; their outputs are then complete.

        Parameters
        ----------
        items : sequence of BatchItem
        """
        for item in items:
            entry = self.entry(item)
            if entry is None or entry["status"] != "pending" or not is_complete(item):
                continue
            record = json.loads(item.output.with_name(item.output.name + ".json").read_text())["deblur"]
            psf = record.get("psf", {})
            self.set(item, "done", iterations=record.get("iterations"), time_s=record.get("elapsed_s"),
                     calibration=_calibration_id(psf))

    def write(self):
        """Write the manifest atomically (a temporary file renamed over the old one)."""
        from lensmotion.atomic import write_text_atomic

        document = {"version": 1, "command": self.command,
                    "updated": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                    "items": sorted(self.entries.values(), key=lambda entry: entry[self.key_field])}
        write_text_atomic(self.path, json.dumps(document, indent=1) + "\n")


def _calibration_id(psf):
    """The stored calibration's id in a deblur sidecar's ``psf`` entry, or None for another PSF source."""
    return psf.get("id") if psf.get("source") == "calibration" else None


def deblur_item(params, seed_sequence):
    """Run one single-input deblur (module level, for the worker processes or Dask's worker threads).

    Parameters
    ----------
    params : dict
        ``input``, ``output`` and ``options`` (the deblur options as command-line words).
    seed_sequence : numpy.random.SeedSequence
        Unused: deblurring draws nothing.

    Returns
    -------
    dict
        ``status`` (``done`` or ``failed``), ``time_s``, and ``iterations``, ``calibration`` and ``psf`` or
        ``error`` (the one-line message a single run would print).
    """
    from lensmotion.cli import CliError
    from lensmotion.cli import deblur as deblur_command

    start = time.perf_counter()
    try:
        args = deblur_command.item_args(params["input"], params["output"], params["options"])
        report = deblur_command.deblur_one(args, show_progress=False)
    except (CliError, ValueError, OSError) as error:
        return {"status": "failed", "time_s": time.perf_counter() - start, "error": str(error)}
    except Exception as error:  # noqa: BLE001 - any failure of one item is recorded, the batch goes on
        return {"status": "failed", "time_s": time.perf_counter() - start,
                "error": f"{type(error).__name__}: {error}"}
    psf = report.get("psf", {})
    return {"status": "done", "time_s": time.perf_counter() - start, "iterations": report.get("iterations"),
            "calibration": _calibration_id(psf), "psf": psf,
            "error": None}
