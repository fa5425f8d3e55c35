"""Whole-arm tick: 9 collision objects of the LWR4 against a 10-segment person (human_reaches_in).

Runs the scenario in process (closed loop, the plant judging) and reports the controller's tick
(state → τ, `SafetyController.compute` only) over all ticks and over the ticks with the person
within d_max, with the number of (link, segment) pairs evaluated per tick. Prints measured
figures only; issue 8's target is p99 ≤ 1.5 ms.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from energy_safety_controller.experiments import load_scenario  # noqa: E402
from energy_safety_controller.simulation import run  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    a = ap.parse_args(argv)
    scn = load_scenario("human_reaches_in", a.duration)
    t0 = time.perf_counter()
    out = run(scn, progress=False)
    log, tick = out["log"], out["tick_us"]
    near = np.any(np.isfinite(log["distance"]) & (log["distance"] <= scn.controller["safety.d_max_m"]), axis=1)
    evaluated = np.sum(np.isfinite(log["distance"]), axis=1)
    print(f"human_reaches_in, {a.duration:.1f} s simulated ({len(tick)} ticks, wall {time.perf_counter() - t0:.0f} s)")
    print(f"{'ticks':<34} {'n':>6} {'median [us]':>12} {'p99 [us]':>10} {'max [us]':>10}")
    for name, sel in (("all", np.ones(len(tick), bool)), ("person within d_max", near)):
        if sel.any():
            t = tick[sel]
            print(f"{name:<34} {int(sel.sum()):6d} {np.median(t):12.1f} {np.percentile(t, 99):10.1f} {np.max(t):10.1f}")
    print(f"pairs within d_max per tick (plant): median {np.median(evaluated[near]) if near.any() else 0:.0f}, "
          f"max {int(np.max(evaluated))} of {log['distance'].shape[1]}")
    print(f"ticks by status: {out['ticks_by_status']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
