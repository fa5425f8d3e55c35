"""make demo: the paper's five scenarios in process and through ROS (bringup + bags), one report."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .bag_io import fresh_bag, plant_log, read_run
from .configs import urdf_path
from .dynamics import RobotModel
from .failsafe import Outcome
from .experiments import PAPER, SCENARIOS, TABLE_KEYS, _fmt, config_dir, evaluate, load_scenario, run_scenarios


def ros_run(name: str, out: Path, duration=None, reuse=False) -> dict:
    bag = out / f"{name}_bag"
    if not (reuse and bag.exists()):
        fresh_bag(bag, "report")
        cmd = [sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", name, "--bag", str(bag)]
        if duration:
            cmd += ["--duration", str(duration)]
        print(f"[report] ROS run: {' '.join(cmd[2:])}", flush=True)
        t0 = time.monotonic()
        r = subprocess.run(cmd)
        if r.returncode != 0:
            raise RuntimeError(f"bringup for {name} exited with {r.returncode}")
        print(f"[report] {name}: bringup done in {time.monotonic() - t0:.0f} s", flush=True)
    print(f"[report] {name}: measuring {bag}", flush=True)
    scn = load_scenario(name, duration)
    run = read_run(bag)
    log = plant_log(run, scn.controller, scn.sim, until_s=scn.duration_s)
    tick = np.array([s["tick_time_us"] for s in run["solver"]]) if run["solver"] else np.zeros(1)
    counts = {k: sum(1 for s in run["solver"] if int(s.get("outcome", 2)) == o.value)
              for k, o in (("solved", Outcome.SOLVED), ("yielding", Outcome.YIELDING),
                           ("relaxed", Outcome.RELAXED), ("fallback", Outcome.FALLBACK))}
    robot = RobotModel(urdf_path(scn.controller))
    metrics = evaluate(scn, {"log": log, "controller": SimpleNamespace(robot=robot), "tick_us": tick,
                             "ticks_by_status": counts})
    subprocess.run([sys.executable, "-m", "energy_safety_controller.plot_bag", str(bag), "--out", str(out),
                    "--params", str(config_dir() / f"{name}.yaml")], check=True)
    return metrics


def bringup_composed(name: str, out: Path, realtime: bool, duration=None, who: str = "report") -> Path:
    """bringup --composed for one scenario; returns its fresh plant log (an earlier run's log there
    is removed first, never judged as this run's). Raises if bringup fails."""
    log_path = out / f"{name}_{'realtime' if realtime else 'fast'}.npz"
    log_path.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", name, "--composed",
           "--plant-log", str(log_path)] + (["--realtime"] if realtime else [])
    if duration:
        cmd += ["--duration", str(duration)]
    print(f"[{who}] composed run: {' '.join(cmd[2:])}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    r = subprocess.run(cmd, stderr=subprocess.DEVNULL if realtime else None)   # realtime: the overrun warnings
    if r.returncode != 0:
        raise RuntimeError(f"bringup --composed for {name} exited with {r.returncode}")
    print(f"[{who}] {name}: composed run done in {time.monotonic() - t0:.0f} s; measuring {log_path}",
          file=sys.stderr, flush=True)
    return log_path


def composed_run(name: str, out: Path, realtime: bool, duration=None, reuse=False) -> dict:
    """The scenario in the robot's process (bringup --composed): judged in a PyBullet replica from
    control_node's plant log (every period's state and torque), with the loop's counts. `reuse`:
    judge the plant log an earlier run left in `out`, if there is one, instead of running."""
    from .run_log import load_run  # noqa: PLC0415
    log_path = out / f"{name}_{'realtime' if realtime else 'fast'}.npz"
    if not (reuse and log_path.exists()):
        log_path = bringup_composed(name, out, realtime, duration)
    else:
        print(f"[report] {name}: re-measuring {log_path}", file=sys.stderr, flush=True)
    return judge_plant_log(name, load_run(log_path), duration)


def judge_plant_log(name: str, run: dict, duration=None) -> dict:
    """evaluate() on a control_node run, measured in the replica; adds the loop's figures."""
    scn = load_scenario(name, duration)
    log = plant_log(run, scn.controller, scn.sim, until_s=scn.duration_s)
    counts = {k: sum(1 for s in run["solver"] if int(s.get("outcome", 2)) == o.value)
              for k, o in (("solved", Outcome.SOLVED), ("yielding", Outcome.YIELDING),
                           ("relaxed", Outcome.RELAXED), ("fallback", Outcome.FALLBACK))}
    robot = RobotModel(urdf_path(scn.controller))
    exec_us = np.asarray(run["exec_s"], float) * 1e6
    metrics = evaluate(scn, {"log": log, "controller": SimpleNamespace(robot=robot), "tick_us": exec_us[np.isfinite(exec_us)],
                             "ticks_by_status": counts})
    kinds = np.asarray(run["kind"])
    metrics["periods_missed_fraction"] = float(np.mean(kinds != "commanded")) if len(kinds) else None
    # the machine's state during the run: the update's time, and how late the loop woke (real time)
    late_us = np.asarray(run.get("lateness_s", []), float) * 1e6
    late_us = late_us[np.isfinite(late_us)]
    ex = exec_us[np.isfinite(exec_us)]
    metrics["update_p50_us"] = float(np.percentile(ex, 50)) if ex.size else None
    metrics["wakeup_lateness_p99_us"] = float(np.percentile(late_us, 99)) if late_us.size else None
    return metrics


ACCEPTANCE = [  # (scenario, metric, rule text, predicate)
    ("free_motion", "max_position_error_m", "<= 5e-3 (paper)", lambda v: v <= 5e-3),
    ("free_motion", "max_orientation_error_rad", "<= 2.3e-2 (paper)", lambda v: v <= 2.3e-2),
    ("free_motion", "max_limit_ratio", ">= 0.95, 0 violations", lambda v: v >= 0.95),
    ("free_motion", "peak_indicator_over_limit", ">= 3", lambda v: v >= 3),
    ("nearby_constrained", "max_energy_excess_J", "<= 1e-4", lambda v: v <= 1e-4),
    ("nearby_constrained", "waypoints_missed", "0, >= 3 cycles", lambda v: v == 0),
    ("nearby_constrained", "cycles_completed", ">= 3", lambda v: v >= 3),
    ("collision_unconstrained", "first_contact_time_s", "touches O1", lambda v: v is not None),
    ("collision_constrained", "first_contact_time_s", "touches O1", lambda v: v is not None),
    ("collision_unconstrained", "impact_kinetic_energy_J", "S one step before contact", "info"),
    ("collision_constrained", "impact_kinetic_energy_J", "<= 1/10 of unconstrained", None),
    ("collision_unconstrained", "peak_impact_force_N", "first 5 ms of contact", "info"),
    ("collision_constrained", "peak_impact_force_N", "< unconstrained", None),
    ("stop_before_obstacle", "first_contact_time_s", "none", lambda v: v is None),
    ("stop_before_obstacle", "final_distance_m", "0.2 ± 5e-3 (paper: 0.2)", lambda v: abs(v - 0.2) <= 5e-3),
    ("stop_before_obstacle", "min_distance_m", ">= 0.199", lambda v: v >= 0.199),
    ("stop_before_obstacle", "final_speed_m_s", "< 1e-3", lambda v: v < 1e-3),
]


def _check(m: dict, scenario, key, pred):
    if scenario not in m:
        return ""
    v = m[scenario].get(key)
    if pred == "info":
        return ""
    if pred is None:  # relative rules
        a, b = m.get("collision_unconstrained", {}), m.get("collision_constrained", {})
        if key == "impact_kinetic_energy_J":
            ok = None not in (a.get(key), b.get(key)) and a[key] >= 10 * b[key]
        else:
            ok = b.get(key, 1e9) < a.get(key, 0)
    else:
        ok = pred(v)
    return "yes" if ok else "NO"


def acceptance_table(columns: dict) -> str:
    """Each acceptance row for each column (label → {scenario: metrics})."""
    head = "| scenario | metric | acceptance | " + " | ".join(f"{c} | met" for c in columns) + " |"
    lines = [head, "|---|---|---|" + "---|---|" * len(columns)]
    for scenario, key, rule, pred in ACCEPTANCE:
        cells = [f"{_fmt(m.get(scenario, {}).get(key))} | {_check(m, scenario, key, pred)}" for m in columns.values()]
        lines.append(f"| {scenario} | {key} | {rule} | " + " | ".join(cells) + " |")
    viol = lambda m: sum(m.get(k, 0) for k in ("joint_position_violations", "joint_velocity_violations", "torque_violations"))
    for scenario in ("free_motion", "nearby_constrained"):
        lines.append(f"| {scenario} | limit violations | 0 | " +
                     " | ".join(f"{viol(m.get(scenario, {}))} | " for m in columns.values()) + " |")
    lines.append("| all | max_energy_excess_solved_J | ≤ 1e-4 | " + " | ".join(
        f"{_fmt(max((v.get('max_energy_excess_solved_J') or 0.0) for v in m.values()) if m else None)} | "
        for m in columns.values()) + " |")
    # every step judged: the periods a real-time loop missed (a held torque, then the brake) are
    # no tick's answer, and nothing bounds their energy: shown, not hidden in the solved row
    lines.append("| all | max_energy_excess_J, every step (held and braked ones too) | reported | " + " | ".join(
        f"{_fmt(max((v.get('max_energy_excess_J') or 0.0) for v in m.values()) if m else None)} "
        f"({sum(v.get('ticks_in_excess', 0) - v.get('ticks_in_excess_solved', 0) for v in m.values())} "
        f"unsolved steps over) | " for m in columns.values()) + " |")
    for key in ("ticks_relaxed", "ticks_fallback"):
        lines.append(f"| all | {key} | 0 | " + " | ".join(f"{sum(v.get(key, 0) for v in m.values())} | "
                                                          for m in columns.values()) + " |")
    for key, label in (("periods_missed_fraction", "periods missed (held or braked)"),
                       ("update_p50_us", "update p50 (the tick) [µs]"),
                       ("wakeup_lateness_p99_us", "wake-up lateness p99 [µs]"),
                       ("fast_vs_in_process_max_dq_rad", "max abs(q − q_in-process) [rad]")):
        if any(key in v for m in columns.values() for v in m.values()):
            worst = [max((v[key] for v in m.values() if v.get(key) is not None), default=None) for m in columns.values()]
            lines.append(f"| all (worst) | {label} | | " + " | ".join(f"{_fmt(w)} | " for w in worst) + " |")
    return "\n".join(lines)


def report(columns: dict, out: Path) -> str:
    lines = ["# energy_safety_controller — results against Meguenani et al., IROS 2015", "",
             "All values are measured in the plant (PyBullet state; for ROS runs, the recorded states",
             "replayed into a PyBullet replica), never taken from the controller's prediction.",
             "", "## Acceptance", "", acceptance_table(columns), "",
             "## All metrics", "", "| scenario | metric | paper | " + " | ".join(columns) + " |",
             "|---|---|---|" + "---|" * len(columns)]
    for name in SCENARIOS:
        paper = PAPER.get(name, {})
        for k in TABLE_KEYS + ["joint_position_violations", "joint_velocity_violations", "torque_violations",
                               "periods_missed_fraction", "fast_vs_in_process_max_dq_rad"]:
            vals = [m.get(name, {}).get(k) for m in columns.values()]
            if any(k in m.get(name, {}) for m in columns.values()):
                lines.append(f"| {name} | {k} | {paper.get(k, '')} | " + " | ".join(_fmt(v) for v in vals) + " |")
    lines += ["", "Figures: `in_process/NAME.png` (in-process) and `ros/NAME_bag.png` (from a DDS run's bag).", ""]
    return "\n".join(lines)


COLUMNS = {"in_process": "in-process", "fast": "control_node, fast", "realtime": "control_node, 1 kHz real time",
           "dds": "DDS lockstep (bag)"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="demo_report", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--scenario", action="append", choices=SCENARIOS)
    ap.add_argument("--duration", type=float, default=None, help="override every scenario's duration [s]")
    ap.add_argument("--readme", action="store_true",
                    help="also write the acceptance table into README.md (source tree)")
    ap.add_argument("--dds", action="store_true",
                    help="add the DDS lockstep column (separate sim and controller processes, a bag): slow on 2 cores")
    ap.add_argument("--reuse", action="store_true",
                    help="re-measure existing results (in_process/metrics.json, ros/*_bag, ros/*_fast.npz and "
                         "*_realtime.npz plant logs) instead of running")
    a = ap.parse_args(argv)
    names = a.scenario or SCENARIOS
    (a.out / "ros").mkdir(parents=True, exist_ok=True)
    done = a.out / "in_process" / "metrics.json"
    t0 = time.monotonic()
    if a.reuse and done.exists():
        in_proc = {k: v for k, v in json.loads(done.read_text())["scenarios"].items() if k in names}
    else:
        print("[report] in-process runs", flush=True)
        in_proc = run_scenarios(names, a.out / "in_process", a.duration)
    columns = {COLUMNS["in_process"]: in_proc, COLUMNS["fast"]: {}, COLUMNS["realtime"]: {}}
    for i, name in enumerate(names):
        print(f"[report] {name} ({i + 1}/{len(names)}), {time.monotonic() - t0:.0f} s so far", flush=True)
        fast = composed_run(name, a.out / "ros", realtime=False, duration=a.duration, reuse=a.reuse)
        ref = a.out / "in_process" / name / "log.npz"
        if ref.exists():   # the fast mode carries the lockstep column: shown equal, scenario by scenario
            fast["fast_vs_in_process_max_dq_rad"] = fast_equality(a.out / "ros" / f"{name}_fast.npz", ref)
        columns[COLUMNS["fast"]][name] = fast
        columns[COLUMNS["realtime"]][name] = composed_run(name, a.out / "ros", realtime=True, duration=a.duration,
                                                          reuse=a.reuse)
        if a.dds:
            columns.setdefault(COLUMNS["dds"], {})[name] = ros_run(name, a.out / "ros", a.duration, a.reuse)
    (a.out / "ros" / "metrics.json").write_text(json.dumps({"columns": columns}, indent=2, default=str))
    text = report(columns, a.out)
    (a.out / "REPORT.md").write_text(text)
    print(text)
    print(f"[report] wrote {a.out / 'REPORT.md'} ({time.monotonic() - t0:.0f} s)")
    if a.readme:
        from .params import replace_block  # noqa: PLC0415
        readme = Path(__file__).resolve().parents[1] / "README.md"
        readme.write_text(replace_block(readme.read_text(), "acceptance", acceptance_table(columns)))
        print(f"[report] wrote the acceptance table into {readme}")
    return 0


def fast_equality(plant_log_path: Path, in_process_log: Path) -> float:
    """max |q| difference between a fast control_node run (the state before each step) and the
    in-process run (the state after each step), over their common steps."""
    from .run_log import load_run  # noqa: PLC0415
    q = load_run(plant_log_path)["q"][1:]
    with np.load(in_process_log) as z:
        ref = z["q"]
    n = min(len(q), len(ref))
    return float(np.max(np.abs(q[:n] - ref[:n]))) if n else float("nan")


if __name__ == "__main__":
    sys.exit(main())
