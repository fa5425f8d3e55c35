"""make bench-kernels: (k) the tick with the Python kernels against the compiled ones, side by side.

The inputs of one closed-loop run per scenario (nearby_constrained: points mode; human_reaches_in:
the whole arm) are recorded once, then replayed into two fresh controllers side by side, one with
`solver.kernels: python`, one with `compiled`: at each state both compute, in alternating order.
Each tick's time and sections (SafetyController.last_timing_s), and the largest |Δτ| between the
two controllers' answers. Merged into bench/results.json under "kernels"; prints figures only.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_perf import RESULTS, SECTIONS, _f, log, machine, record_inputs, stats  # noqa: E402

from energy_safety_controller import controller as ctl  # noqa: E402
from energy_safety_controller.experiments import load_scenario  # noqa: E402
from energy_safety_controller.params import replace_block  # noqa: E402

KINDS = ("python", "compiled")
SCENARIOS = {"nearby_constrained": "points mode", "human_reaches_in": "whole arm"}


def _replay_side_by_side(cfgs: dict, calls):
    """Recorded inputs fed to one fresh controller per kernel set, tick by tick: at each state
    each controller computes in turn, the order alternating, so that the machine's drift (large
    here: the same replay's p50 moves by ±40 % from one minute to the next) falls on both alike.
    {kind: (tick µs, sections µs, τ per tick)}."""
    ctrls = {k: ctl.SafetyController(cfg) for k, cfg in cfgs.items()}
    out = {k: ([], [], []) for k in cfgs}
    order = list(cfgs)
    i = 0
    for kind, a in calls:
        if kind != "compute":
            for c in ctrls.values():
                getattr(c, kind)(*a)
            continue
        for k in (order if i % 2 == 0 else order[::-1]):
            c = ctrls[k]
            t0 = time.perf_counter()
            tau, _ = c.compute(*a)
            dt = time.perf_counter() - t0
            total, sections, taus = out[k]
            total.append(dt * 1e6)
            tm = c.last_timing_s
            sections.append([getattr(tm, s) * 1e6 for s in SECTIONS])
            taus.append(np.array(tau))
        i += 1
    return out


def compare(name: str, seconds: float, turns: int) -> dict:
    scn = load_scenario(name, seconds)
    log(f"(k) {name}: recording {seconds:g} s of inputs")
    calls, _ = record_inputs(scn)
    cfgs = {k: scn.controller.replace({"solver.kernels": k}) for k in KINDS}
    got = {k: ([], []) for k in KINDS}
    worst = 0.0
    for i in range(turns):
        t0 = time.monotonic()
        r = _replay_side_by_side(cfgs, calls)
        for k in KINDS:
            got[k][0].extend(r[k][0])
            got[k][1].extend(r[k][1])
        worst = max(worst, float(np.max(np.abs(np.array(r["python"][2]) - np.array(r["compiled"][2])))))
        log(f"(k) {name}, replay {i + 1}/{turns} ({time.monotonic() - t0:.0f} s): tick p50 "
            + ", ".join(f"{k} {np.percentile(r[k][0], 50):.0f} µs" for k in KINDS))
    out = {"what": SCENARIOS[name], "ticks_per_replay": len(r["python"][0]), "turns": turns,
           "max_tau_diff_Nm": worst}
    for kind, (total, sec) in got.items():
        sec = np.array(sec)
        out[kind] = {"tick_us": stats(total), "sections_us": {s: stats(sec[:, j]) for j, s in enumerate(SECTIONS)}}
    out["tick_p50_ratio"] = out["python"]["tick_us"]["p50"] / out["compiled"]["tick_us"]["p50"]
    return out


def readme_table(res: dict) -> str:
    k = res.get("kernels")
    if not k:
        return ""
    m = k["machine"]
    L = [f"(k) The tick's kernels (`solver.kernels`), Python against compiled, the same recorded inputs replayed "
         f"side by side, tick by tick ({m['cpu']}, {m['date']}; median / p99 [µs]):", "",
         "| scenario | kernels | tick | model | rows | assembly | solve | telemetry | tick p50 ratio | max τ diff [N·m] |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in k["runs"].items():
        for kind in KINDS:
            s = r[kind]["sections_us"]
            extra = (f"{r['tick_p50_ratio']:.2f}× | {r['max_tau_diff_Nm']:.1e}" if kind == "compiled" else " | ")
            L.append(f"| {name} ({r['what']}, {r['turns']} × {r['ticks_per_replay']} ticks) | {kind} | "
                     f"{_f(r[kind]['tick_us']['p50'])} / {_f(r[kind]['tick_us']['p99'])} | "
                     + " | ".join(f"{_f(s[x]['p50'])} / {_f(s[x]['p99'])}" for x in SECTIONS) + f" | {extra} |")
    return "\n".join(L)


def write_readme(res: dict) -> None:
    readme = Path(__file__).resolve().parents[1] / "README.md"
    readme.write_text(replace_block(readme.read_text(), "kernels", readme_table(res)))
    log(f"wrote the kernels section of {readme}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points-s", type=float, default=10.0, help="recorded seconds of nearby_constrained (default 10)")
    ap.add_argument("--whole-arm-s", type=float, default=7.0, help="recorded seconds of human_reaches_in (default 7)")
    ap.add_argument("--turns", type=int, default=2, help="side-by-side replays (default 2)")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results file to merge into")
    ap.add_argument("--readme", action="store_true", help="measure nothing: write the README's section from the file")
    a = ap.parse_args(argv)
    res = json.loads(a.out.read_text()) if a.out.exists() else {}
    if not a.readme:
        t0 = time.monotonic()
        res["kernels"] = {"machine": machine(), "runs": {
            "nearby_constrained": compare("nearby_constrained", a.points_s, a.turns),
            "human_reaches_in": compare("human_reaches_in", a.whole_arm_s, a.turns)}}
        res["kernels"]["wall_s"] = time.monotonic() - t0
        a.out.write_text(json.dumps(res, indent=1) + "\n")
        log(f"wrote {a.out}")
    print(readme_table(res))
    write_readme(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
