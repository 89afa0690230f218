"""Work on threads for the whole-frame numpy passes: the usable core count and blocks run on a pool."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

__all__ = ["cpu_count", "run_blocks"]


def cpu_count():
    """Cores this process may run on (its affinity mask where the platform has one), at least 1."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def run_blocks(function, count, workers):
    """``[function(i) for i in range(count)]``, on up to ``workers`` threads (numpy, scipy.fft and ctypes calls
    release the GIL, so blocks of rows run in parallel); in order, on the caller's thread when one worker or block.

    Parameters
    ----------
    function : callable
        ``function(i)`` for a block index ``i``.
    count : int
        Number of blocks.
    workers : int
        Threads at most.

    Returns
    -------
    list
        The results in block order.
    """
    if workers <= 1 or count <= 1:
        return [function(index) for index in range(count)]
    with ThreadPoolExecutor(max_workers=min(workers, count)) as pool:
        return list(pool.map(function, range(count)))
