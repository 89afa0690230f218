"""Benchmark of the hardware-in-the-loop simulation: wall time per simulated second, beside physics-only baselines.

Runs a parabolic program (T = 500 ms by default) with the compiled firmware in the loop, on the native lens model
(the firmware's and the lens's ticks in one C loop) and on the Python one, then replays the drive that run produced
open loop through the lens model alone (the physics without the firmware and protocol): in C, in Python with the
batched whole-tick integration, and in Python forced through the sub-step loop (the naive per-sub-step
integration). Prints a table, or one JSON object with ``--json``.

Usage: ``python benchmarks/bench_hil.py [--exposure-s 0.5] [--displacement 1000] [--segments 20] [--repeats 3]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from lensmotion import designers
from lensmotion.hil import simulate_program
from lensmotion.lens_model import LensModel, LensParams


def _best_of(repeats, function):
    best = float("inf")
    value = None
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        best = min(best, time.perf_counter() - start)
    return best, value


def _replay(drive, engine, substeps_only=False):
    lens = LensModel(LensParams(), rng=1, engine=engine)
    if substeps_only:
        lens._tick_batched = lambda *args: None
    lens.reset()
    for row in drive:
        lens.step(row)
    return lens.substep_ticks


def main(argv=None):
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--exposure-s", type=float, default=0.5)
    parser.add_argument("--displacement", type=float, default=1000.0)
    parser.add_argument("--segments", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    program = designers.parabolic(args.exposure_s, args.displacement, args.segments)
    hil_s, result = _best_of(args.repeats, lambda: simulate_program(program, rng=1))
    python_hil_s, _ = _best_of(args.repeats, lambda: simulate_program(program, lens=LensParams(), rng=1,
                                                                      lens_engine="python"))
    drive = result.drive_duty
    simulated_s = len(drive) * 1e-3
    native_physics_s, _ = _best_of(args.repeats, lambda: _replay(drive, "native"))
    physics_s, substep_ticks = _best_of(args.repeats, lambda: _replay(drive, "python"))
    naive_s, _ = _best_of(args.repeats, lambda: _replay(drive, "python", substeps_only=True))
    rows = {
        "hil (firmware + protocol + native lens model)": hil_s,
        "baseline: hil on the Python lens model": python_hil_s,
        "lens model alone, native, drive replayed tick by tick": native_physics_s,
        "baseline: lens model alone, Python, drive replayed": physics_s,
        "baseline: lens model alone, Python, naive per-sub-step loop": naive_s,
    }
    report = {
        "program": f"parabolic T={args.exposure_s:g} s d={args.displacement:g} N_s={args.segments}",
        "simulated_s": simulated_s,
        "ticks": int(len(drive)),
        "substep_fallback_ticks": int(substep_ticks),
        "wall_s": {name: float(value) for name, value in rows.items()},
        "wall_s_per_simulated_s": {name: float(value / simulated_s) for name, value in rows.items()},
        "rms_tracking_error_positions": result.rms_tracking_error_positions,
        "repeats": args.repeats,
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['program']}: {simulated_s:.3f} s simulated ({len(drive)} ticks, "
          f"{substep_ticks} through the sub-step loop), best of {args.repeats}")
    width = max(len(name) for name in rows)
    for name, value in rows.items():
        print(f"  {name:<{width}}  {value * 1e3:8.1f} ms   {value / simulated_s:6.3f} s per simulated s")
    rms = np.round([result.rms_tracking_error_positions[k] for k in ("x", "y", "overall")], 3)
    print(f"  rms tracking error over the exposure (x, y, overall): {rms.tolist()} positions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
