"""(h) The loop in the robot's process (control_node, bringup --composed), and (d') the DDS real-time
path's held/braked steps by period. Figures only, never a pass/fail.

- points mode at 1 kHz (nearby_constrained): missed periods, the longest run of misses, wake-up
  lateness p99, cycle time (read + update + write) p99, energy excess on solved ticks judged in a
  PyBullet replica from the plant log; the same with a CPU hog on one core;
- the whole arm at 1 kHz (human_reaches_in): missed periods and the update's time;
- each real-time setting away from its default in turn, on shorter runs; the loop alone with and
  without lock_memory, a few runs each (its stalls are rare and long: one run does not show them);
- the fast mode's steps per second;
- the DDS path (separate sim and controller) at 1, 2, 4 and 10 ms.

Standalone: `python bench/bench_composed.py` merges its keys into bench/results.json.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
RESULTS = ROOT / "bench" / "results.json"
# each real-time setting set away from its default in turn: (what the row does, the override)
SETTINGS_CHANGED = {"process_host": ("off", "loop.host:=thread"), "thread_priority": ("off", "thread_priority:=0"),
                    "lock_memory": ("on", "lock_memory:=true"), "gc_freeze": ("off", "loop.gc_freeze:=false"),
                    "switch_interval": ("off", "loop.switch_interval_s:=0.005"),
                    "compiled_kernels": ("off", "solver.kernels:=python")}
LOCK_MEMORY_RUNS = 3   # the loop alone, with and without mlockall, this many runs each, interleaved
WAKE_SPIN_RUNS = 3     # control_node with loop.wake_spin_s at its default and at 0, this many runs each, interleaved
LOOP_CPU_RUNS, LOOP_CPU_S = 4, 30.0   # bringup with the loop's CPU kept for it (--loop-cpu auto) and off, interleaved


def log(msg):
    print(f"[bench_composed] {msg}", file=sys.stderr, flush=True)


def _pct(a, q):
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else None


def loop_figures(run: dict) -> dict:
    """Missed periods, runs of misses, lateness, cycle and update times from a plant log."""
    kinds = np.asarray(run["kind"])
    missed = kinds != "commanded"
    longest, cur = 0, 0
    for m in missed:
        cur = cur + 1 if m else 0
        longest = max(longest, cur)
    st = run.get("loop_stats", {})
    return {"periods": int(len(kinds)), "missed_fraction": float(missed.mean()) if len(kinds) else None,
            "held": int(np.sum(kinds == "held")), "braked": int(np.sum(kinds == "braked")),
            "max_consecutive_misses": int(longest), "overruns": st.get("overruns"),
            "wakeup_lateness_us": {"p50": _pct(run["lateness_s"], 50) and _pct(run["lateness_s"], 50) * 1e6,
                                   "p99": _pct(run["lateness_s"], 99) and _pct(run["lateness_s"], 99) * 1e6},
            "cycle_us": {"p50": (_pct(run["cycle_s"], 50) or 0) * 1e6, "p99": (_pct(run["cycle_s"], 99) or 0) * 1e6},
            "update_us": {"p50": (_pct(run["exec_s"], 50) or 0) * 1e6, "p99": (_pct(run["exec_s"], 99) or 0) * 1e6},
            "wall_s": st.get("wall_s")}


def composed(work: Path, scenario: str, seconds: float, realtime=True, extra=(), hog=False, judge=True) -> dict:
    from energy_safety_controller.report import judge_plant_log  # noqa: PLC0415
    from energy_safety_controller.run_log import load_run  # noqa: PLC0415
    tag = f"{scenario}_{'rt' if realtime else 'fast'}_{abs(hash((extra, hog))) % 10**6}"
    path = work / f"{tag}.npz"
    params = [e for e in extra if e.startswith("--")]          # bringup's own options
    overrides = [e for e in extra if not e.startswith("--")]   # control_node's parameters
    if overrides:
        f = work / f"{tag}.yaml"
        f.write_text("control_node:\n  ros__parameters:\n" + "".join(
            f"    {e.split(':=')[0]}: {e.split(':=')[1]}\n" for e in overrides))
        params.append("--params")
        params.append(str(f))
    cmd = [sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", scenario, "--composed",
           "--duration", str(seconds), "--plant-log", str(path), "--timeout", str(seconds * 20 + 120), *params]
    if realtime:
        cmd.append("--realtime")
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
    try:
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.monotonic() - t0
    finally:
        if hog_proc is not None:
            hog_proc.kill()        # ours, by PID
            hog_proc.wait()
    if r.returncode != 0 or not path.exists():
        return {"returncode": r.returncode}
    run = load_run(path)
    out = {"scenario": scenario, "seconds": seconds, "mode": "realtime" if realtime else "fast", "hog": hog,
           "settings_off": [e for e in extra], "bringup_wall_s": wall, **loop_figures(run)}
    if judge == "whole_arm":   # every state's (link, part) pairs in a PyBullet replica (bag_io.arm_log)
        from energy_safety_controller.bag_io import arm_log  # noqa: PLC0415
        from energy_safety_controller.experiments import limit_params, load_scenario  # noqa: PLC0415
        from energy_safety_controller.metrics import whole_arm_metrics  # noqa: PLC0415
        scn = load_scenario(scenario, seconds)
        t0 = time.monotonic()
        alog = arm_log(run, scn.controller, scn.sim, until_s=scn.duration_s, workers=2)
        m = whole_arm_metrics(alog, limit_params(scn.controller))
        out["judge_wall_s"] = time.monotonic() - t0
        out["max_energy_excess_solved_J"] = m.get("max_energy_excess_solved_J")
        out["max_energy_excess_relaxed_J"] = m.get("max_energy_excess_relaxed_J")
        out["ticks_solved"] = int(np.sum(alog["outcome"] == 0))
    elif judge:
        m = judge_plant_log(scenario, run, seconds)
        out["max_energy_excess_solved_J"] = m.get("max_energy_excess_solved_J")
        out["max_energy_excess_J"] = m.get("max_energy_excess_J")
        out["ticks_solved"] = m.get("ticks_solved")
    return out


LOOP_ALONE = r"""
import json, sys
import numpy as np
from energy_safety_controller import realtime
from energy_safety_controller.control_loop import ControlLoop, SimulatedRobot
from energy_safety_controller.controller import SafetyController
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.params import BY_NAME
from energy_safety_controller.plant import make_plant
seconds = float(sys.argv[1])
scn = load_scenario("nearby_constrained", seconds)
plant = make_plant(scn.sim, scn.controller)
kinds = []
loop = ControlLoop(SimulatedRobot(plant, scn.controller["brake.gain_1_s"],
                                      scn.controller["limits.braking_acceleration_rad_s2"]), SafetyController(scn.controller),
                   scn.sim["sim.max_hold_steps"], on_period=lambda p: kinds.append(p.kind), warn=lambda s: None,
                   wake_spin_s=BY_NAME["loop.wake_spin_s"].default)
realtime.set_thread_priority(50)
realtime.set_switch_interval(1e-4)
realtime.keep_collector_out(True)
refused = realtime.lock_memory() if sys.argv[2] == "1" else None
s = loop.run(seconds).summary()
k = np.array(kinds)
print(json.dumps({"periods": len(k), "missed_fraction": float(np.mean(k != "commanded")),
                  "max_consecutive_misses": s["max_consecutive_misses"],
                  "update_us": {"mean": s["execution_time_s"]["mean"] * 1e6, "p99": s["execution_time_s"]["p99"] * 1e6},
                  "wakeup_lateness_us": {"p99": s["wakeup_lateness_s"]["p99"] * 1e6,
                                         "max": max(loop.stats.lateness_s) * 1e6},
                  "lock_memory": sys.argv[2] == "1", "refused": refused, "wake_spin_s": loop.wake_spin_s}))
"""


OVERRUN_RECOVERY = r"""
import json, sys, time
import numpy as np
from energy_safety_controller import realtime
from energy_safety_controller.control_loop import ControlLoop, SimulatedRobot
from energy_safety_controller.controller import SafetyController
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.params import BY_NAME
from energy_safety_controller.simulation import HumanSource, person_world
from energy_safety_controller.plant import make_plant
seconds, first, every, stall_s = (float(a) for a in sys.argv[1:5])
scn = load_scenario("human_reaches_in", seconds + 1.0)
human = HumanSource(scn.human)
plant = make_plant(scn.sim, scn.controller, human.true_keypoints(0.0))
ctrl = SafetyController(scn.controller)
world = person_world(plant, ctrl, scn.sim, human)
periods = []
robot = SimulatedRobot(plant, scn.controller["brake.gain_1_s"], scn.controller["limits.braking_acceleration_rad_s2"],
                       link_contacts=True)
loop = ControlLoop(robot, ctrl, scn.sim["sim.max_hold_steps"], world=world, warn=lambda s: None,
                   on_period=lambda p: periods.append((p.kind, p.lateness_s)), wake_spin_s=BY_NAME["loop.wake_spin_s"].default)
stalled = []
def stall(k):
    if k >= first and (k - first) % every == 0:
        stalled.append(k)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < stall_s:
            pass
loop.stall = stall
realtime.set_thread_priority(50)
realtime.set_switch_interval(1e-4)
realtime.keep_collector_out(True)
s = loop.run(seconds).summary()
kinds = np.array([k for k, _ in periods])
late = np.array([x for _, x in periods])
after, lost = [], []   # per stall: the periods not answered from it on, and the next answer's wake-up lateness
for k in stalled:
    j = k
    while j < len(kinds) and kinds[j] != "commanded":
        j += 1
    lost.append(j - k)
    if j < len(kinds):
        after.append(late[j])
# the held check at the state a tick just answered: the tick's rows taken, and built anew (side by side)
reused, rebuilt = [], []
for _ in range(300):
    world(plant.t)
    st = robot.read()
    tau, _ = ctrl.compute(st.t_s, st.q, st.qd, st.tau_applied)
    t0 = time.perf_counter(); ctrl.meets_energy_rows(st.t_s, st.q, st.qd, tau); t1 = time.perf_counter()
    ctrl._tick_rows = None
    ctrl.meets_energy_rows(st.t_s, st.q, st.qd, tau); t2 = time.perf_counter()
    reused.append(t1 - t0); rebuilt.append(t2 - t1)
    robot.write(tau)
print(json.dumps({"stalls": len(stalled), "stall_s": stall_s,
                  "periods_lost_per_stall": {"p50": float(np.median(lost)), "mean": float(np.mean(lost)),
                                             "max": int(max(lost))} if lost else None,
                  "overruns": s["overruns"], "missed_fraction": float(np.mean(kinds != "commanded")),
                  "lateness_after_catch_up_us": {"p50": float(np.median(after)) * 1e6 if after else None,
                                                 "p90": float(np.percentile(after, 90)) * 1e6 if after else None},
                  "held_check_us": {"tick_rows_taken": float(np.median(reused)) * 1e6,
                                    "rows_built_anew": float(np.median(rebuilt)) * 1e6}}))
"""


def overrun_recovery(seconds: float, first_period: int = 4000, every: int = 150, stall_s: float = 1.15e-3) -> dict:
    """The loop alone (real time, SCHED_FIFO), human_reaches_in with its scripted person, a busy stall
    of `stall_s` in the update every `every` periods from `first_period`: how many periods each
    costs (the run of periods not answered from it: 2 at least, held then braked), the wake-up
    lateness of the first answered period after the catch-up, and the held check's cost with the
    late tick's rows and with rows built anew."""
    r = subprocess.run([sys.executable, "-c", OVERRUN_RECOVERY, str(seconds), str(first_period), str(every),
                        str(stall_s)], cwd=ROOT, capture_output=True, text=True)
    try:
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"returncode": r.returncode, "stderr": r.stderr[-500:]}


def loop_alone(seconds: float, lock: bool = False) -> dict:
    """The same loop (plant + controller, real time, SCHED_FIFO) in a process without ROS: what the
    tick and the step leave when no executor shares the GIL (`lock`: with lock_memory)."""
    r = subprocess.run([sys.executable, "-c", LOOP_ALONE, str(seconds), str(int(lock))], cwd=ROOT,
                       capture_output=True, text=True)
    try:
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"returncode": r.returncode, "stderr": r.stderr[-500:]}


def dds_by_period(work: Path, seconds: float) -> dict:
    from bench_ros import realtime_run  # noqa: PLC0415
    out = {}
    for ms in (1, 2, 4, 10):
        log(f"(d') DDS real time at {ms} ms, {seconds} s, no recorder")
        r = realtime_run(seconds, work, period_s=ms * 1e-3, record=False)
        out[str(ms)] = r.get("held_or_braked_fraction")
    return out


def interleaved(rounds: int, run) -> dict:
    """An A/B: `rounds` rounds of run("on") then run("off"), as {way: [figures, ...]}."""
    out = {way: [] for way in ("on", "off")}
    for _ in range(rounds):
        for way in out:
            out[way].append(run(way))
    return out


def composed_section(seconds: float, short_s: float, dds_s: float, whole_arm_s: float) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        log(f"(h) composed, points mode, 1 kHz real time, nearby_constrained, {seconds} s")
        res["points"] = composed(work, "nearby_constrained", seconds)
        log(f"(h) the same with a CPU hog on one core, {seconds} s")
        res["points_hog"] = composed(work, "nearby_constrained", seconds, hog=True)
        log(f"(h) composed, whole arm, 1 kHz real time, human_reaches_in, {whole_arm_s} s")
        res["whole_arm"] = composed(work, "human_reaches_in", whole_arm_s, judge="whole_arm")
        log(f"(h) the loop alone (no ROS in the process), nearby_constrained, {short_s} s")
        res["loop_alone"] = loop_alone(short_s)
        log(f"(h) the catch-up after an overrun: the loop alone, whole arm, stalls from 4 s, {short_s} s")
        res["overrun_recovery"] = overrun_recovery(short_s)
        log(f"(h) fast mode, nearby_constrained, {short_s} s")
        res["fast"] = composed(work, "nearby_constrained", short_s, realtime=False, judge=False)
        log(f"(h) fast mode, python kernels (solver.kernels: python), nearby_constrained, {short_s} s")
        res["fast_python_kernels"] = composed(work, "nearby_constrained", short_s, realtime=False, judge=False,
                                              extra=("solver.kernels:=python",))
        res["settings"] = {"defaults": composed(work, "nearby_constrained", short_s, judge=False)}
        for name, (way, override) in SETTINGS_CHANGED.items():
            log(f"(h) real-time settings: {name} {way}, {short_s} s")
            res["settings"][f"{name}_{way}"] = composed(work, "nearby_constrained", short_s, extra=(override,),
                                                        judge=False)
        log(f"(h) wake spin at its default and off (loop.wake_spin_s:=0), {WAKE_SPIN_RUNS} × {short_s} s each")
        res["wake_spin_ab"] = interleaved(WAKE_SPIN_RUNS, lambda way: composed(
            work, "nearby_constrained", short_s, judge=False, extra=() if way == "on" else ("loop.wake_spin_s:=0.0",)))
        log(f"(h) the loop's CPU kept for it and not (bringup --loop-cpu off), {LOOP_CPU_RUNS} × {LOOP_CPU_S} s each")
        res["loop_cpu_ab"] = interleaved(LOOP_CPU_RUNS, lambda way: composed(
            work, "nearby_constrained", LOOP_CPU_S, judge=False, extra=() if way == "on" else ("--loop-cpu=off",)))
        log(f"(h) the loop alone, lock_memory on and off, {LOCK_MEMORY_RUNS} × {short_s} s each")
        res["lock_memory_ab"] = interleaved(LOCK_MEMORY_RUNS, lambda way: loop_alone(short_s, lock=way == "on"))
        res["dds_realtime_held_fraction_by_period_ms"] = dds_by_period(work, dds_s)
    return res


def summary(res: dict) -> None:
    """The issue's keys at the top level of results.json."""
    c = res.get("composed")
    if not c:
        return
    p, h, w, f = c["points"], c["points_hog"], c["whole_arm"], c["fast"]
    res["composed_missed_fraction"] = p.get("missed_fraction")
    res["composed_max_consecutive_misses"] = p.get("max_consecutive_misses")
    res["composed_wakeup_p99_us"] = p.get("wakeup_lateness_us", {}).get("p99")
    res["composed_cycle_p99_us"] = p.get("cycle_us", {}).get("p99")
    res["composed_max_energy_excess_solved_J"] = p.get("max_energy_excess_solved_J")
    res["composed_whole_arm_missed_fraction"] = w.get("missed_fraction")
    res["composed_whole_arm_max_energy_excess_solved_J"] = w.get("max_energy_excess_solved_J")
    res["composed_hog_missed_fraction"] = h.get("missed_fraction")
    res["fast_mode_steps_per_s"] = (f["periods"] / f["wall_s"]) if f.get("wall_s") else None
    res["dds_realtime_held_fraction_by_period_ms"] = c["dds_realtime_held_fraction_by_period_ms"]


COMPOSED_TARGETS = [  # (key, label, target, met) — the real-time issue's table
    ("composed_missed_fraction", "1 kHz, points mode (nearby_constrained): missed periods", "≤ 0.1 %", lambda v: v <= 1e-3),
    ("composed_max_consecutive_misses", "the same: longest run of misses", "≤ 2", lambda v: v <= 2),
    ("composed_wakeup_p99_us", "the same: wake-up lateness p99 [µs]", "≤ 100", lambda v: v <= 100),
    ("composed_cycle_p99_us", "the same: cycle time (read + update + write) p99 [µs]", "≤ 600", lambda v: v <= 600),
    ("composed_max_energy_excess_solved_J", "the same: energy excess on solved ticks, in the plant [J]", "≤ 1e-4",
     lambda v: v <= 1e-4),
    ("composed_whole_arm_missed_fraction", "1 kHz, whole arm (human_reaches_in): missed periods", "≤ 1 %", lambda v: v <= 0.01),
    ("composed_whole_arm_max_energy_excess_solved_J", "the same: energy excess on solved ticks, every (link, part) "
     "pair in the plant [J]", "≤ 1e-4", lambda v: v <= 1e-4),
    ("composed_hog_missed_fraction", "1 kHz, points mode, CPU hog on one core: missed periods", "≤ 2 %", lambda v: v <= 0.02),
    ("fast_mode_steps_per_s", "fast mode, nearby_constrained [steps/s]", "≥ 2000", lambda v: v >= 2000),
]


def _shown(key, v):
    if v is None:
        return "not measured"
    if key.endswith("fraction"):
        return f"{100 * v:.2f} %"
    return f"{v:.2g}" if abs(v) < 0.01 else f"{v:.0f}"


def supported_period(held_by_ms: dict, tolerated: float = 0.01) -> str:
    """The shortest measured period whose held-or-braked fraction stays within `tolerated`."""
    ok = [int(k) for k, v in held_by_ms.items() if v is not None and v <= tolerated]
    if not ok:
        return f"No measured period keeps held or braked steps within {100 * tolerated:.0f} % on this machine."
    return (f"The DDS path holds a {min(ok)} ms period on this machine (held or braked ≤ {100 * tolerated:.0f} %); "
            "shorter periods need control_node.")


def _worse(row: dict, base: dict) -> bool:
    """A row more than doubles the defaults' missed periods."""
    return row.get("missed_fraction") is not None and row["missed_fraction"] > 2 * base["missed_fraction"] + 2e-3


def _switching(keys) -> str:
    """'switching off a, b and on c' from row keys such as 'gc_freeze_off'."""
    by_way = {}
    for k in keys:
        name, way = k.rsplit("_", 1)
        by_way.setdefault(way, []).append(name.replace("_", " "))
    return "switching " + " and ".join(f"{way} {', '.join(names)}" for way, names in by_way.items())


def settings_text(st: dict, lock_ab: dict | None) -> list:
    """What the settings rows show (the defaults against each setting changed), and the loop-alone
    lock_memory A/B."""
    base = st.get("defaults", st.get("all_on", {}))
    if base.get("missed_fraction") is None:
        return []
    changed = {k: v for k, v in st.items() if k not in ("defaults", "all_on")}
    worse = [k for k, v in changed.items() if _worse(v, base)]
    rest = [k for k in changed if k not in worse]
    L = ["", "Settings, one run each (15 s), against the defaults: " + (_switching(worse) if worse else "no change")
         + " more than doubles the missed periods" + (": those defaults are kept. " if worse else ". ")
         + ("The others (" + _switching(rest) + ") stay within the run-to-run spread of these short runs; their "
            "defaults are not claimed to help. " if rest else "")
         + "With the process host the loop's process has one thread: the switch interval cannot act "
         "there, and its row shows these short runs' spread, not the setting's worth."]
    if lock_ab and all(lock_ab.get(w) for w in ("on", "off")):
        def fig(way):
            runs = [r for r in lock_ab[way] if "periods" in r]
            late = [r["wakeup_lateness_us"]["max"] / 1e3 for r in runs]
            return (f"{len(runs)} runs: longest miss runs {', '.join(str(r['max_consecutive_misses']) for r in runs)}, "
                    f"longest wake-up lateness {', '.join(f'{x:.1f}' for x in late)} ms")
        L += ["", "`lock_memory` (mlockall(MCL_CURRENT | MCL_FUTURE), as ros2_control locks), the loop alone: on, "
              + fig("on") + "; off, " + fig("off") + ". On this VM the locked process is at times woken tens of "
              "ms late (we did not pin down why; turning off malloc's trimming and mmap, as the RT wiki advises, "
              "did not stop it), so `lock_memory` is off by default; on a robot PC with a real-time kernel, "
              "measure it (this A/B) before switching it on."]
    return L


def _and(items) -> str:
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else "".join(items)


def wake_spin_text(ab: dict | None) -> list:
    """What the interleaved runs with and without the wake spin show: medians over the runs, and
    the figures the spin lowers in every run (the highest run with it below the lowest without)."""
    runs = {w: [r for r in (ab or {}).get(w, []) if "periods" in r] for w in ("on", "off")}
    if not all(runs.values()):
        return []
    from energy_safety_controller.params import BY_NAME  # noqa: PLC0415
    spin_us = BY_NAME["loop.wake_spin_s"].default * 1e6
    figs = {"update p50": lambda r: r["update_us"]["p50"], "wake-up p99": lambda r: r["wakeup_lateness_us"]["p99"] or 0.0,
            "cycle p99": lambda r: r["cycle_us"]["p99"], "missed periods": lambda r: 100 * r["missed_fraction"]}
    vals = {k: {w: [f(r) for r in runs[w]] for w in runs} for k, f in figs.items()}
    clearly = [k for k, v in vals.items() if max(v["on"]) < min(v["off"])]
    rest = [k for k in figs if k not in clearly]

    def shown(k, xs):
        return ", ".join(f"{x:.2f}" if k == "missed periods" else f"{x:.0f}" for x in xs)
    return ["", f"`loop.wake_spin_s` ({spin_us:.0f} µs: the loop sleeps to that long before each deadline, then "
            f"polls the clock to it), control_node, {min(len(runs['on']), len(runs['off']))} interleaved runs "
            "each, on against off: "
            + "; ".join(f"{k} {shown(k, v['on'])} against {shown(k, v['off'])} {'%' if k == 'missed periods' else 'µs'}"
                        for k, v in vals.items()) + ". "
            + (f"In every run the spin lowers the {_and(clearly)}" if clearly else "No figure is lower in every run with the spin")
            + (f"; the {_and(rest)} stay within the runs' spread" if rest else "")
            + (". The same update runs faster after polling than after a sleep here (our guess, not measured: "
               "the VM deschedules a sleeping vCPU and the tick starts cold)" if "update p50" in clearly else "")
            + f". The spin costs up to {spin_us:.0f} µs of each period on one core; the loop still sleeps "
            "at least a tenth of every period (a SCHED_FIFO thread that never sleeps is throttled by the "
            "kernel for milliseconds)."]


def loop_cpu_text(ab: dict | None) -> list:
    """The interleaved runs with the loop's CPU kept for it and without: per run, side by side."""
    runs = {w: [r for r in (ab or {}).get(w, []) if "periods" in r] for w in ("on", "off")}
    if not all(runs.values()):
        return []

    def fig(way):
        rs = runs[way]
        missed = ", ".join("%.3f" % (100 * r["missed_fraction"]) for r in rs)
        longest = ", ".join(str(r["max_consecutive_misses"]) for r in rs)
        cycle = ", ".join("%.0f" % r["cycle_us"]["p99"] for r in rs)
        return f"missed {missed} %, longest miss runs {longest}, cycle p99 {cycle} µs"
    clean = {w: sum(r["missed_fraction"] == 0.0 for r in runs[w]) for w in runs}
    return ["", f"The loop's CPU kept for it (`bringup --composed --realtime` puts the loop on the last CPU, "
                f"control_node's `cpu_affinity`, and itself and every node it starts on the others; "
                f"`--loop-cpu off`: no pinning), nearby_constrained, {len(runs['on'])} interleaved runs of "
                f"{runs['on'][0]['seconds']:g} s each, kept against not: " + fig("on") + "; against " + fig("off")
                + f". Runs without a miss: {clean['on']} of {len(runs['on'])} kept, {clean['off']} of "
                f"{len(runs['off'])} not."]


def overrun_text(o: dict | None) -> list:
    """The catch-up after an overrun, from overrun_recovery's figures."""
    if not o or "periods_lost_per_stall" not in o or not o["periods_lost_per_stall"]:
        return []
    lost, late, hc = o["periods_lost_per_stall"], o["lateness_after_catch_up_us"], o["held_check_us"]
    return ["", f"The catch-up after an overrun (the loop alone, whole arm near the person, a "
                f"{o['stall_s'] * 1e3:.2f} ms stall in {o['stalls']} updates): each cost {lost['p50']:g} periods "
                f"at the median (mean {lost['mean']:.1f}, at most {lost['max']}; 2 is the least: held, then braked), and "
                f"the next answer woke {late['p50']:.0f} µs late at the median ({late['p90']:.0f} µs p90). The robot's "
                "catch-up steps run in the loop's thread, so what they cost delays the next update; the hold's "
                "check takes the late tick's own rows "
                f"({hc['tick_rows_taken']:.0f} µs, against {hc['rows_built_anew']:.0f} µs with the rows built anew, "
                "at the same states in the same run)."]


def readme_table(res: dict) -> str:
    """The Performance section's part for the robot's process, from results.json alone."""
    c = res.get("composed")
    if not c:
        return "(h) not measured: `python bench/bench_composed.py`."
    m = c["machine"]
    L = [f"**(h) The loop in the robot's process** (`control_node`, `bringup --composed --realtime`, with its "
         f"obstacle or human node), measured by `make bench` on {m['cpu']}, {m['cores']} cores, {m['date']}.", "",
         "| metric | target | measured | met |", "|---|---|---|---|"]
    for key, label, target, ok in COMPOSED_TARGETS:
        v = res.get(key)
        L.append(f"| {label} | {target} | {_shown(key, v)} | {'' if v is None else 'yes' if ok(v) else '**no**'} |")
    L += ["", "| run | periods | missed | held / braked | longest miss run | wake-up p50 / p99 [µs] | "
              "update p50 / p99 [µs] | cycle p50 / p99 [µs] |", "|---|---|---|---|---|---|---|---|"]
    rows = [("points, 1 kHz", c["points"]), ("points, 1 kHz, CPU hog", c["points_hog"]),
            ("whole arm, 1 kHz", c["whole_arm"]), ("fast mode", c["fast"])] + \
        ([("fast mode, python kernels", c["fast_python_kernels"])] if "fast_python_kernels" in c else []) + [(f"settings: {k.replace('_', ' ')}", v) for k, v in c["settings"].items()]
    for name, r in rows:
        if "periods" not in r:
            L.append(f"| {name} | failed (exit {r.get('returncode')}) | | | | | | |")
            continue
        w, u, cy = r["wakeup_lateness_us"], r["update_us"], r["cycle_us"]
        L.append(f"| {name} | {r['periods']} | {100 * r['missed_fraction']:.2f} % | {r['held']} / {r['braked']} | "
                 f"{r['max_consecutive_misses']} | {w['p50'] or 0:.0f} / {w['p99'] or 0:.0f} | {u['p50']:.0f} / {u['p99']:.0f} | "
                 f"{cy['p50']:.0f} / {cy['p99']:.0f} |")
    fp = c.get("fast_python_kernels", {})
    if fp.get("wall_s") and c["fast"].get("wall_s"):
        L += ["", f"Fast mode: {c['fast']['periods'] / c['fast']['wall_s']:.0f} steps/s with the compiled kernels, "
                  f"{fp['periods'] / fp['wall_s']:.0f} with the Python ones (`solver.kernels: python`; one run each, "
                  "one after the other)."]
    alone = c.get("loop_alone", {})
    p, w = c["points"], c["whole_arm"]
    if "periods" in p and "missed_fraction" in alone:
        fits = alone["missed_fraction"] <= 1e-3
        st = c.get("settings", {})
        thread = st.get("process_host_off", {}).get("missed_fraction")
        L += ["", "Why: the loop alone (the same plant and controller in real time, SCHED_FIFO"
                  + (f", a {alone['wake_spin_s'] * 1e6:.0f} µs wake spin" if alone.get("wake_spin_s") else "")
                  + f", no ROS in the "
                  f"process) misses {100 * alone['missed_fraction']:.2f} % of its periods (update mean "
                  f"{alone['update_us'].get('mean', alone['update_us'].get('p50', 0)):.0f} µs, p99 "
                  f"{alone['update_us']['p99']:.0f} µs, plus the plant's step)"
                  + (": the tick fits the period; " if fits else ": the tick's tail reaches the period; ")
                  + f"control_node, its loop in a process of its own (`loop.host: process`, the default), misses "
                  f"{100 * p['missed_fraction']:.2f} %"
                  + (f"; with the loop in a thread beside the executor (`loop.host: thread`, sharing its GIL), "
                     f"{100 * thread:.2f} % (the settings rows: 15 s runs)" if thread is not None else "")
                  + f". The whole-arm update (p50 {w.get('update_us', {}).get('p50', 0):.0f} µs, p99 "
                  f"{w.get('update_us', {}).get('p99', 0):.0f} µs) and the step do not always fit 1 ms: "
                  f"{100 * (w.get('missed_fraction') or 0):.2f} % of its periods are held or braked, in runs of up to "
                  f"{w.get('max_consecutive_misses', 0)} (a stale answer "
                  "never outlives `sim.max_hold_steps`, "
                  "then the brake law; held only while the joints stay within their bounds and the energy rows "
                  "of the state it is held at are met; make demo's 1 kHz column judges every step) and the task "
                  "cannot be tracked"
                  + (f" (judged in a PyBullet replica, every state's (link, part) pairs, in "
                     f"{w['judge_wall_s']:.0f} s for a {w['seconds']:g} s run: the largest energy excess on a solved "
                     f"tick is {w['max_energy_excess_solved_J']:.2g} J)" if w.get("judge_wall_s") is not None
                     and w.get("max_energy_excess_solved_J") is not None else "")
                  + ". The tick's arithmetic kernels, its model stage, its task stage, the observer's step, the "
                  "conservative rows and its pairs (points mode and whole arm: coal's distances too) are compiled "
                  "(`solver.kernels`, (k)); the contact monitor, the rows' bookkeeping and the telemetry are still "
                  "Python, and compiling them is the way to 1 kHz from here."
                  + (f" Points mode's cycle p99 ({p['cycle_us']['p99']:.0f} µs) is the update's tail (p99 "
                     f"{p['update_us']['p99']:.0f} µs) plus the plant's read and write (about "
                     f"{p['cycle_us']['p50'] - p['update_us']['p50']:.0f} µs, the cycle's and the update's medians "
                     f"apart); the loop alone's update p99 is {alone['update_us']['p99']:.0f} µs: the rest of the "
                     "tail comes with the ROS processes running beside it (in one 30 s run we looked into, the slow "
                     "cycles came in bursts, the whole loop slower, the first second's the longest; the nodes' "
                     "start-up, we think, not shown)." if p.get("cycle_us", {}).get("p99") else "")]
        L += settings_text(st, c.get("lock_memory_ab"))
        L += wake_spin_text(c.get("wake_spin_ab"))
        L += loop_cpu_text(c.get("loop_cpu_ab"))
        L += overrun_text(c.get("overrun_recovery"))
    d = res.get("dds_realtime_held_fraction_by_period_ms", {})
    L += ["", "**(d') The DDS path in real time** (separate sim and controller processes, no recorder): held or "
              "braked steps by period: " + ", ".join(f"{k} ms: {_shown('fraction', v)}" for k, v in d.items()) + ". "
          + supported_period(d)]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="1 kHz points-mode runs, with and without the hog [s]")
    ap.add_argument("--short-s", type=float, default=15.0, help="each settings run and the fast-mode run [s]")
    ap.add_argument("--dds-s", type=float, default=20.0, help="each DDS period's run [s]")
    ap.add_argument("--whole-arm-s", type=float, default=25.0, help="the whole-arm run [s]")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    res = json.loads(a.out.read_text()) if a.out.exists() else {}
    from bench_ros import machine  # noqa: PLC0415
    res["composed"] = {"machine": machine(), **composed_section(a.seconds, a.short_s, a.dds_s, a.whole_arm_s)}
    summary(res)
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: res[k] for k in res if k.startswith(("composed_", "fast_mode", "dds_realtime"))}, indent=1))
    log(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
