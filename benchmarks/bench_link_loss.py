"""Time 1000 commands over the pty emulator on a clean line and at 5% byte loss + 5% byte corruption both ways.

The commands are the upload of a 1000-move program into the controller's store (``store_begin``, 1000
``store_move``, ``store_commit``), sent through :class:`lensmotion.link.Link` with its window of frames in flight.
Afterwards the emulator's store file is read back without the firmware: every move must be there exactly once
and in order (the firmware's own CRC-32 check at ``store_commit`` says the same). The target (issue 12) is the
lossy upload within 3x the clean one. Baseline in the same run: the same link with redundancy off
(``max_redundancy=1``: one copy at a time, go back on every loss), capped at ``--baseline-cap-s``.

Usage: ``python benchmarks/bench_link_loss.py [--moves N] [--rate R] [--repeat K] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from lensmotion import designers, store, units
from lensmotion.device import open_port
from lensmotion.emulator import EmulatorProcess
from lensmotion.link import Link, LinkError


def lissajous_program(moves):
    """A closed curve of ``moves`` points, 2 ticks apart (``moves`` + 1 store records with the start move)."""
    t = np.arange(moves)
    phase = 2 * np.pi * t / moves
    xy = np.stack([2048 + 300 * np.sin(3 * phase), 2048 + 200 * np.sin(2 * phase)], axis=1)
    return designers.polyline(xy, units.ticks_to_seconds(2 * t))


def upload_through_link(program, rate, seed, *, max_redundancy=48, cap_s=None):
    """Store ``program`` on a fresh emulator at byte loss and corruption ``rate``; time it and read back the store.

    Returns
    -------
    dict
        ``seconds``, ``commands``, ``results_ok`` (every ack ``ok``), ``exact`` (the store holds the moves
        exactly once, in order), ``link`` (the link's counters), or ``error`` if the link gave up or ``cap_s``
        passed.
    """
    upload = store.store_messages(program.to_messages(), arm_at_boot=False)
    expected = [(m["x_positions_q8"], m["y_positions_q8"], m["duration_ticks"]) for m in upload[1:-1]]
    with tempfile.TemporaryDirectory() as folder:
        store_path = pathlib.Path(folder) / "store.bin"
        faults = ("--drop-rate", rate, "--corrupt-rate", rate) if rate else ()
        report = {"commands": len(upload)}
        with EmulatorProcess("--seed", seed, "--store", store_path, *faults) as emulator:
            port = open_port(emulator.path)
            link = Link(port, ack_timeout_s=0.01, give_up_s=30.0, max_attempts=1000,
                        max_redundancy=max_redundancy)
            began = time.monotonic()  # the handshake is part of the time: it suffers the line as the upload does

            def give_up_after_cap(ticket):
                if cap_s is not None and time.monotonic() - began > cap_s:
                    raise TimeoutError(f"still uploading after {cap_s} s")

            try:
                link.identify()  # anchors the numbering: a fresh controller takes any first sequence number
                results = link.send_all(upload, give_up_after_cap)
                report["seconds"] = time.monotonic() - began
                report["results_ok"] = all(result == "ok" for result in results)
                report["refused"] = [(k, result) for k, result in enumerate(results) if result != "ok"][:5]
            except (LinkError, TimeoutError) as error:
                report["error"] = str(error)
                report["seconds"] = time.monotonic() - began
            report["link"] = link.stats.to_dict()
            port.close()
            emulator.stop()
        if report.get("results_ok"):
            stored = store.parse_store_image(store_path.read_bytes())
            report["exact"] = [tuple(move) for move in stored.moves] == expected
    return report


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=0.05, help="byte loss and byte corruption rate, each")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--baseline-cap-s", type=float, default=60.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    program = lissajous_program(args.moves - 1)
    runs = {"clean": [], "lossy": []}
    for k in range(args.repeat):
        runs["clean"].append(upload_through_link(program, 0.0, 100 + k))
        runs["lossy"].append(upload_through_link(program, args.rate, 100 + k))
    baseline = upload_through_link(program, args.rate, 100, max_redundancy=1, cap_s=args.baseline_cap_s)
    clean_s = float(np.median([run["seconds"] for run in runs["clean"]]))
    lossy_s = float(np.median([run["seconds"] for run in runs["lossy"]]))
    summary = {
        "commands": runs["clean"][0]["commands"],
        "rate": args.rate,
        "clean_s": clean_s,
        "lossy_s": lossy_s,
        "ratio": lossy_s / clean_s,
        "target_ratio": 3.0,
        "all_exact": all(run.get("exact") and run.get("results_ok") for group in runs.values() for run in group),
        "lossy_runs": runs["lossy"],
        "baseline_no_redundancy": baseline,
    }
    if args.json:
        print(json.dumps(summary, indent=1))
        return
    print(f"{summary['commands']} commands through the link, pty emulator, median of {args.repeat}")
    print(f"  clean line                         {clean_s:7.2f} s")
    print(f"  {args.rate:.0%} loss + {args.rate:.0%} corruption   {lossy_s:7.2f} s   "
          f"({summary['ratio']:.2f}x clean; target 3x)")
    for run in runs["lossy"]:
        link = run["link"]
        print(f"    {run['seconds']:6.2f} s  exact={run.get('exact')}  bytes={link['bytes_written']}  "
              f"retransmissions={link['retransmissions']}  redundant copies={link['redundant_copies']}")
    state = baseline.get("error") or f"{baseline['seconds']:.2f} s, exact={baseline.get('exact')}"
    print(f"  baseline, one copy at a time        {state}")
    print(f"  every run exactly once and in order: {summary['all_exact']}")


if __name__ == "__main__":
    main()
