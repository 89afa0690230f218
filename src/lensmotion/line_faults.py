"""Fault injection on one direction of a serial line: bytes dropped, corrupted, duplicated and delayed, seeded.

Each byte is dropped, corrupted (XOR with a random non-zero byte) or duplicated with the given probabilities, and
delayed by ``delay_ticks`` (with probability ``delay_rate``; the bytes behind a delayed byte wait with it, as a
serial line keeps order). The emulator (:mod:`lensmotion.emulator`) puts one on each direction of its line.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

__all__ = ["FaultConfig", "ByteFaults"]


@dataclass(frozen=True)
class FaultConfig:
    """Fault injection of one direction of the line.

    Parameters
    ----------
    drop_rate, corrupt_rate, duplicate_rate : float
        Probability per byte of losing it, of flipping some of its bits, of sending it twice (0..1).
    delay_ticks : int
        Latency in 1 ms ticks added to a delayed byte (0: none).
    delay_rate : float
        Probability per byte of being delayed (1: a constant latency for every byte).
    """

    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    duplicate_rate: float = 0.0
    delay_ticks: int = 0
    delay_rate: float = 1.0

    def __post_init__(self):
        for name in ("drop_rate", "corrupt_rate", "duplicate_rate", "delay_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a probability in 0..1, got {value!r}")
        if int(self.delay_ticks) != self.delay_ticks or self.delay_ticks < 0:
            raise ValueError(f"delay_ticks must be a non-negative whole number, got {self.delay_ticks!r}")

    @property
    def active(self):
        """Whether any fault is injected."""
        return bool(self.drop_rate or self.corrupt_rate or self.duplicate_rate or self.delay_ticks)


class ByteFaults:
    """One direction of a faulty serial line: bytes go in on a tick and come out, damaged, on a later tick.

    Parameters
    ----------
    config : FaultConfig
    rng : int or numpy.random.Generator, optional
        Seed or generator of the fault draws.

    Attributes
    ----------
    dropped, corrupted, duplicated, delayed : int
        Bytes affected so far.
    """

    def __init__(self, config, rng=None):
        self.config = config
        self._rng = np.random.default_rng(rng)
        self._queue = collections.deque()
        self._last_release = 0
        self.dropped = self.corrupted = self.duplicated = self.delayed = 0

    def push(self, data, tick):
        """Put ``data`` on the line at ``tick``."""
        if not data:
            return
        c = self.config
        if not c.active:
            self._queue.append((tick, bytes(data)))
            return
        values = np.frombuffer(bytes(data), dtype=np.uint8).copy()
        draws = self._rng.random((values.size, 4))
        flips = self._rng.integers(1, 256, size=values.size, dtype=np.uint8)
        corrupt = draws[:, 1] < c.corrupt_rate
        np.bitwise_xor(values, flips, out=values, where=corrupt)
        keep = draws[:, 0] >= c.drop_rate
        kept = int(np.count_nonzero(keep))
        self.dropped += values.size - kept
        self.corrupted += int(np.count_nonzero(corrupt & keep))
        if not c.duplicate_rate and not c.delay_ticks:
            # the common case, in a few array operations: every byte leaves on this tick, in order
            if kept:
                self._queue.append((tick, values[keep].tobytes()))
            return
        repeat = np.where(keep, 1 + (draws[:, 2] < c.duplicate_rate), 0)
        delayed = (draws[:, 3] < c.delay_rate) & keep if c.delay_ticks else np.zeros(values.size, bool)
        self.duplicated += int((repeat == 2).sum())
        self.delayed += int(delayed.sum())
        out = np.repeat(values, repeat)
        release = np.repeat(np.where(delayed, tick + int(c.delay_ticks), tick), repeat)
        if out.size == 0:
            return
        release = np.maximum.accumulate(np.maximum(release, self._last_release))
        self._last_release = int(release[-1])
        edges = np.flatnonzero(np.diff(release)) + 1
        for chunk, at in zip(np.split(out, edges), release[np.r_[0, edges]]):
            self._queue.append((int(at), chunk.tobytes()))

    def pop(self, tick):
        """Bytes that leave the line by ``tick`` (in order)."""
        out = []
        queue = self._queue
        while queue and queue[0][0] <= tick:
            out.append(queue.popleft()[1])
        return b"".join(out)

    def counts(self):
        """The fault counters as a dict."""
        return {"dropped": self.dropped, "corrupted": self.corrupted, "duplicated": self.duplicated,
                "delayed": self.delayed}
