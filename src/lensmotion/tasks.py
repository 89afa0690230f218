"""Seeded independent tasks, run here, on a local pool of worker processes, or on a Dask cluster.

Every task is a plain module-level function ``function(params, seed_sequence) -> result`` of a JSON-like
parameter dict. Its randomness comes only from ``seed_sequence = SeedSequence(base_seed, spawn_key=hash(params))``,
never from the worker or the order of execution, so the results are the same in this process, on a local pool
of 1 or 16 workers, or on a remote Dask scheduler. :func:`open_runner` gives the runner that the sweep and
reproduce commands use: ``--workers 0`` runs here, the default a :class:`concurrent.futures.ProcessPoolExecutor`
(standard library, no Dask needed), ``--scheduler ADDRESS`` a ``distributed.Client`` (the ``dask`` extra).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal

import numpy as np

__all__ = ["task_seed_sequence", "run_tasks", "open_runner", "LocalPool", "SchedulerUnreachableError", "deferred_interrupts",
           "CONNECT_TIMEOUT_S"]

#: How long :func:`open_runner` waits for a Dask scheduler before it gives up (s).
CONNECT_TIMEOUT_S = 5.0

#: Environment of worker processes: each task is single threaded, so numerical libraries get one thread each.
_SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class SchedulerUnreachableError(ConnectionError):
    """The Dask scheduler named by ``--scheduler`` does not answer, or Dask is not installed."""


def _canonical(params):
    """Stable text of a parameter dict (sorted keys, floats by repr), the input of the seed hash."""
    def convert(value):
        if isinstance(value, dict):
            return {str(key): convert(item) for key, item in value.items()}
        if isinstance(value, (list, tuple)):
            return [convert(item) for item in value]
        if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
            return int(value)
        if isinstance(value, (np.floating, float)):
            value = float(value)
            return int(value) if value.is_integer() else repr(value)
        return value

    return json.dumps(convert(params), sort_keys=True, separators=(",", ":"))


def task_seed_sequence(base_seed, params):
    """The seed of one task: ``SeedSequence(base_seed, spawn_key=words of sha256(params))``.

    Parameters
    ----------
    base_seed : int
        Non-negative base seed of the run.
    params : dict
        The task's parameters (JSON-like). Integral floats hash like ints (``1000.0`` and ``1000`` give
        the same seed).

    Returns
    -------
    numpy.random.SeedSequence
        Independent of worker, process and execution order.
    """
    if not (isinstance(base_seed, (int, np.integer)) and not isinstance(base_seed, bool) and base_seed >= 0):
        raise ValueError(f"base seed must be a non-negative integer, got {base_seed!r}")
    digest = hashlib.sha256(_canonical(params).encode()).digest()
    words = tuple(int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4))
    return np.random.SeedSequence(int(base_seed), spawn_key=words)


def _call(function, params, seed_sequence):
    return function(params, seed_sequence)


def _ignore_interrupts():
    """Worker initialiser: Ctrl-C reaches the whole process group; only the parent handles it.

    The worker starts with SIGINT blocked (see :func:`_sigint_blocked`), so a Ctrl-C while it is still importing
    cannot kill it (the pool would then be broken and the parent fail with ``BrokenProcessPool`` instead of the
    interrupt); once ignored, the signal is unblocked.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def deferred_interrupts():
    """Hold Ctrl-C and SIGTERM until the block ends, then act on them as usual (for a step that must not be cut).

    A batch stores a result and records it in its manifest in one step: an interrupt between the two would leave
    the record behind the store. In the main thread the signals' handlers are swapped for ones that only note
    the signal; at the end the previous handlers are restored and the first noted signal is handled by its own
    handler (raising ``KeyboardInterrupt``, or the CLI's ``Terminated``). Elsewhere (no handlers can be set) the
    block runs as it is.
    """
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    names = [name for name in ("SIGINT", "SIGTERM") if hasattr(signal, name)]
    previous = {getattr(signal, name): signal.signal(getattr(signal, name), lambda signum, frame: pending.append(signum))
                for name in names}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if pending:
            handler = previous[pending[0]]
            if callable(handler):
                handler(pending[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(pending[0])


@contextlib.contextmanager
def _sigint_blocked():
    """Block SIGINT in this thread while worker processes are started, so that they inherit it blocked; a Ctrl-C
    meanwhile is delivered here when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class LocalPool:
    """Worker processes on this machine (:class:`concurrent.futures.ProcessPoolExecutor`, spawned, one thread each).

    Parameters
    ----------
    workers : int, optional
        Number of worker processes (default all cores).

    Attributes
    ----------
    workers : int
    """

    def __init__(self, workers=None):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ValueError(f"a local pool needs workers >= 1, got {workers!r}")
        self.workers = workers or os.cpu_count() or 1
        self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_ignore_interrupts)

    def describe(self):
        """One line for reports: what ran the tasks."""
        return f"local pool, {self.workers} worker process{'es' if self.workers != 1 else ''}"

    def run(self, function, parameter_list, seeds, on_done):
        """Run every task; call ``on_done()`` as each finishes; return the results in task order.

        Parameters
        ----------
        function : callable
            Module-level ``function(params, seed_sequence)``.
        parameter_list : list of dict
        seeds : list of numpy.random.SeedSequence
        on_done : callable
            Called as ``on_done(index, result)`` as each task completes (in completion order).

        Returns
        -------
        list
        """
        from concurrent.futures import as_completed

        with _environment(_SINGLE_THREADED), _sigint_blocked():
            futures = [self._executor.submit(_call, function, params, seed)
                       for params, seed in zip(parameter_list, seeds)]
        index_of = {future: index for index, future in enumerate(futures)}
        results = [None] * len(futures)
        try:
            for future in as_completed(futures):
                index = index_of[future]
                results[index] = future.result()
                on_done(index, results[index])
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        return results

    def close(self):
        """Stop the workers (queued tasks are cancelled)."""
        self._executor.shutdown(wait=True, cancel_futures=True)


class _DaskRunner:
    """Tasks on a ``distributed.Client``."""

    def __init__(self, client, description):
        self.client = client
        self._description = description

    def describe(self):
        return self._description

    def run(self, function, parameter_list, seeds, on_done):
        from distributed import as_completed

        futures = self.client.map(_call, [function] * len(parameter_list), parameter_list, seeds, pure=False)
        index_of = {future.key: index for index, future in enumerate(futures)}
        results = [None] * len(futures)
        try:
            for future in as_completed(futures):
                index = index_of[future.key]
                results[index] = future.result()
                on_done(index, results[index])
        except BaseException:
            self.client.cancel(futures)
            raise
        return results


@contextlib.contextmanager
def _environment(values):
    previous = {key: os.environ.get(key) for key in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in previous.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_tasks(function, parameter_list, *, base_seed=0, runner=None, progress=True, description="tasks",
              seed_keys=None, on_result=None, unit="task"):
    """Run ``function(params, seed_sequence)`` for every parameter dict, on ``runner`` or in this process.

    Parameters
    ----------
    function : callable
        A module-level (picklable) function of ``(params, numpy.random.SeedSequence)``.
    parameter_list : sequence of dict
        One dict per task.
    base_seed : int, optional
        Base seed (see :func:`task_seed_sequence`).
    runner : LocalPool or Dask runner, optional
        From :func:`open_runner`; None runs the tasks here, one after the other.
    progress : bool, optional
        Show a tqdm bar on stderr as tasks complete.
    description : str, optional
        Label of the progress bar.
    seed_keys : sequence of str, optional
        Only these parameters enter the seed (default all), so options that do not change the physics
        (e.g. which metrics to record) do not change the random draws.
    on_result : callable, optional
        Called as ``on_result(index, result)`` as each task completes (in completion order), e.g. to record it.
    unit : str, optional
        Unit of the progress bar's rate (default ``task``).

    Returns
    -------
    list
        The results in the order of ``parameter_list``.
    """
    from tqdm.auto import tqdm

    parameter_list = list(parameter_list)
    seeds = [task_seed_sequence(base_seed, params if seed_keys is None else {key: params[key] for key in seed_keys})
             for params in parameter_list]
    bar = tqdm(total=len(parameter_list), desc=description, disable=not progress, leave=False, unit=unit)
    try:
        def done(index, result):
            bar.update()
            if on_result is not None:
                on_result(index, result)

        if runner is None:
            results = []
            for index, (params, seed) in enumerate(zip(parameter_list, seeds)):
                results.append(function(params, seed))
                done(index, results[-1])
            return results
        return runner.run(function, parameter_list, seeds, done)
    finally:
        bar.close()


def _connect(scheduler, timeout_s):
    try:
        from distributed import Client
    except ImportError:
        raise SchedulerUnreachableError(f"--scheduler {scheduler} needs Dask, which is not installed: pip install "
                                        "'lensmotion[dask]' (or run on the local pool without --scheduler)") from None
    try:
        return Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as error:
        raise SchedulerUnreachableError(f"no Dask scheduler answers at {scheduler} within {timeout_s:g} s "
                                        f"({type(error).__name__}: {error})") from None


@contextlib.contextmanager
def open_runner(scheduler=None, workers=None, *, timeout_s=CONNECT_TIMEOUT_S):
    """The runner for :func:`run_tasks`: a Dask client, a local pool, or None (this process).

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); ``workers`` is then ignored. Needs the
        ``dask`` extra.
    workers : int, optional
        Worker processes of the local pool (default all cores); 0 yields None (run in this process).
    timeout_s : float, optional
        How long to wait for the scheduler (default :data:`CONNECT_TIMEOUT_S`).

    Yields
    ------
    LocalPool or Dask runner or None
        Each has ``describe()`` for reports.

    Raises
    ------
    SchedulerUnreachableError
        The scheduler does not answer in time, or Dask is not installed.
    """
    if scheduler is not None:
        client = _connect(scheduler, timeout_s)
        try:
            yield _DaskRunner(client, f"Dask scheduler {scheduler}, {len(client.scheduler_info()['workers'])} workers")
        finally:
            client.close()
        return
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ValueError(f"workers must be a whole number >= 0, got {workers!r}")
    if workers == 0:
        yield None
        return
    pool = LocalPool(workers)
    try:
        yield pool
    finally:
        pool.close()
