"""Draws docs/images/rig-timing.png: both trigger directions of the rig, from firmware-in-the-loop runs.

Top: the controller triggers the camera (the paper): the host's start, the move to the start, the settling, the
trigger output over the exposure, the lens reference and position. Bottom: the camera's hot shoe starts a stored
program: armed and ready at the start, the edge at the trigger input, the first move on the tick that sees it,
the trigger output from that tick. Run: ``python scripts/rig_timing_diagram.py [OUT.png]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from lensmotion import designers, hil, units


def _levels(axes, times_ms, rows):
    """Digital signals as stepped traces, one above the other, named on the y axis."""
    for offset, (_, values) in enumerate(rows):
        axes.step(times_ms, 1.2 * offset + 0.8 * np.asarray(values, dtype=float), where="post", lw=1.2)
    axes.set_yticks([1.2 * offset + 0.4 for offset in range(len(rows))], [label for label, _ in rows], fontsize=8)
    axes.set_ylim(-0.2, 1.2 * len(rows))


def _times_ms(result):
    """Simulation time of each telemetry sample (ms, 0 = the first simulated tick)."""
    return (result.telemetry.program_tick + result.program_start_tick) * units.TICK_S * 1e3


def main(out):
    program = designers.parabolic(0.3, 1000, 44)
    hosted = hil.simulate_program(program, rng=1)
    stored = hil.simulate_stored_program(program, rng=1, edge_after_s=0.02)
    figure = Figure(figsize=(10, 7.5), layout="constrained")
    grid = figure.add_gridspec(4, 2, height_ratios=[1, 1.4, 1, 1.4], width_ratios=[3, 1])
    tick_ms = units.TICK_S * 1e3

    # Controller triggers camera.
    tel = hosted.telemetry
    t_ms = _times_ms(hosted)
    start_ms = hosted.program_start_tick * tick_ms
    axes = figure.add_subplot(grid[0, :])
    _levels(axes, t_ms, [("program running", tel.running), ("trigger output\n(camera exposure)", tel.trigger)])
    axes.axvline(start_ms, color="0.5", lw=0.8, ls=":")
    axes.set_title("Controller triggers camera: `device run` / `shoot --trigger controller`", fontsize=10, loc="left")
    axes = figure.add_subplot(grid[1, :], sharex=axes)
    axes.plot(t_ms, tel.reference[:, 0], lw=1.0, label="reference X")
    axes.plot(t_ms, tel.measured[:, 0], lw=0.8, label="measured X")
    axes.set_ylabel("positions")
    axes.set_xlabel("time (ms)")
    axes.legend(fontsize=8, loc="upper left")

    # Camera triggers controller, zoomed around the edge.
    tel = stored.telemetry
    edge_ms = stored.metadata["trigger_input_edge_s"] * 1e3
    first_ms = stored.metadata["first_move_tick"] * tick_ms
    t_ms = _times_ms(stored)
    axes = figure.add_subplot(grid[2, 0])
    trigger_input = (t_ms < edge_ms) | (t_ms >= edge_ms + 10)  # idles high; the hot shoe closes it for 10 ms
    _levels(axes, t_ms, [("hot shoe at the trigger input", trigger_input), ("armed and ready", tel.armed),
                         ("program running", tel.running), ("trigger output", tel.trigger)])
    axes.axvline(edge_ms, color="C3", lw=0.8, ls="--")
    axes.set_title("Camera triggers controller: `device store` + hot shoe / `shoot --trigger camera`", fontsize=10,
                   loc="left")
    axes = figure.add_subplot(grid[3, 0], sharex=axes)
    axes.plot(t_ms, tel.reference[:, 0], lw=1.0, label="reference X")
    axes.plot(t_ms, tel.measured[:, 0], lw=0.8, label="measured X")
    axes.axvline(edge_ms, color="C3", lw=0.8, ls="--")
    axes.set_ylabel("positions")
    axes.set_xlabel("time (ms)")
    axes.legend(fontsize=8, loc="upper left")

    zoom = figure.add_subplot(grid[2:, 1])
    near = (t_ms >= edge_ms - 3) & (t_ms <= edge_ms + 5)
    zoom.step(t_ms[near], tel.reference[near, 0], where="post", label="reference X (per tick)")
    zoom.axvline(edge_ms, color="C3", lw=1, ls="--", label="edge")
    zoom.axvline(first_ms, color="C2", lw=1, label="first move")
    zoom.set_title(f"edge to first move:\n{(first_ms - edge_ms):.1f} ms (at most 1 tick)", fontsize=9)
    zoom.set_xlabel("time (ms)")
    zoom.legend(fontsize=7)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    return out


if __name__ == "__main__":
    print(main(sys.argv[1] if len(sys.argv) > 1 else "docs/images/rig-timing.png"))
