"""paper_experiments: the five scenarios of Section IV, in process, measured in the plant."""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
from pathlib import Path

import numpy as np

from .configs import CONTACT_SCENARIOS, HUMAN_SCENARIOS, SCENARIOS, config_dir
from .metrics import NEARBY, compute_metrics
from .params import CONTROLLER, HUMAN, OBSTACLE, SIM, config_from_yaml, load_yaml
from .plotting import plot_run
from .safety import EnergyLimitParams
from .simulation import Scenario, run

def scenario_files(name: str, cdir: Path | None = None) -> list[Path]:
    cdir = cdir or config_dir()
    path = cdir / f"{name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"no scenario '{name}' ({path}); known: {SCENARIOS + HUMAN_SCENARIOS + CONTACT_SCENARIOS}")
    return [path]


def load_scenario(name: str, duration_s: float | None = None, cdir: Path | None = None,
                  extra_files=()) -> Scenario:
    files = scenario_files(name, cdir) + [Path(f) for f in extra_files]
    ctrl = config_from_yaml(files, CONTROLLER)
    sim = config_from_yaml(files, SIM)
    dur = duration_s or float(load_yaml(files, "bringup").get("duration_s", 10.0))
    human = config_from_yaml(files, HUMAN) if ctrl["human.keypoint_count"] else None
    return Scenario(name, ctrl, sim, obstacle_configs(files, ctrl), dur, human=human)


def obstacle_configs(files, ctrl) -> list:
    """One obstacle_node config per configured obstacle: the `obstacle_node` section, then (for
    several obstacles) the section named `obstacle_<name>` on top (the node name bringup gives it)."""
    names = ctrl["obstacles.names"]
    out = []
    for i, (name, topic) in enumerate(zip(names, ctrl["obstacles.topics"])):
        sections = ["obstacle_node", "/obstacle_node", f"obstacle_{name}"]
        if len(names) > 1 and i > 0:
            sections = sections[2:]
        out.append(config_from_yaml(files, OBSTACLE, {"topic": topic}, sections=sections))
    return out


def limit_params(cfg) -> EnergyLimitParams | None:
    if not cfg["safety.enabled"]:
        return None
    return EnergyLimitParams(cfg["safety.E_safe_J"], cfg["safety.k_N"], cfg["safety.d_safe_m"],
                             cfg["safety.d_max_m"])


def evaluate(scn: Scenario, out: dict) -> dict:
    c = scn.controller
    rob = out["controller"].robot
    wps = np.asarray(c["trajectory.waypoints_m"], float).reshape(-1, 3)
    T, dwell = c["trajectory.segment_duration_s"], c["trajectory.dwell_s"]
    return compute_metrics(out["log"], limit_params(c), q_lower=rob.position_lower,
                           q_upper=rob.position_upper, qd_limit=rob.velocity_limit,
                           tau_limit=rob.torque_limit, waypoints=wps,
                           leg_period_s=T + dwell, segment_s=T, repeat=c["trajectory.repeat"],
                           tick_us=out["tick_us"], ticks_by_status=out["ticks_by_status"])


def save_log(path: Path, scn: Scenario, log: dict) -> None:
    c = scn.controller
    lp = limit_params(c) or NEARBY
    np.savez_compressed(path, **log, obstacle_radius=np.asarray(c["obstacles.radii_m"], float),
                        control_frames=np.array(c["safety.frames"]),
                        energy_constraint=np.array(bool(c["safety.enabled"])),
                        E_safe=np.array(lp.E_safe_J), k=np.array(lp.k_N),
                        d_safe=np.array(lp.d_safe_m), d_max=np.array(lp.d_max_m))


def figure(path: Path, scn: Scenario, out: dict) -> None:
    log, rob = out["log"], out["controller"].robot
    k = worst_pair(log, limit_params(scn.controller) or NEARBY)
    plot_run(path, f"{scn.name} (in-process, plant state), pair {log['pair_names'][k]}", log["t"],
             log["distance"][:, k], log["indicator"][:, k], log["ee_velocity"], log["qd"],
             log["tau_cmd"], rob.velocity_limit, rob.torque_limit, limit_params(scn.controller),
             NEARBY, np.max(log["contact_force"], axis=1), log.get("outcome"))


def worst_pair(log: dict, limit: EnergyLimitParams) -> int:
    """The pair with the largest S − E_limit over the run (the closest one if none is near)."""
    from .metrics import energy_excess_per_pair  # noqa: PLC0415
    excess, _ = energy_excess_per_pair(log["distance"], log["indicator"], limit)
    worst = np.max(excess, axis=0)
    if np.all(np.isinf(worst)):
        return int(np.argmin(np.nanmin(log["distance"], axis=0)))
    return int(np.argmax(worst))


PAPER = {  # what Section IV reports, for the table
    "free_motion": {"max_position_error_m": "5e-3", "max_orientation_error_rad": "2.3e-2",
                    "limit violations": "0 (Fig. 6)"},
    "nearby_constrained": {"max_energy_excess_J": "<= 0 (Fig. 8a)", "waypoints_missed": "0 (task done, slower)"},
    "collision_unconstrained": {"impact_kinetic_energy_J": "large (Fig. 7)"},
    "collision_constrained": {"impact_kinetic_energy_J": "smaller than Fig. 7 (Fig. 9)"},
    "stop_before_obstacle": {"final_distance_m": "0.2 (Fig. 10)", "first_contact_time_s": "none"},
}
TABLE_KEYS = ["max_position_error_m", "max_orientation_error_rad", "max_limit_ratio",
              "peak_indicator_over_limit", "max_energy_excess_J", "entry_excess_J",
              "min_distance_m", "final_distance_m", "final_speed_m_s", "first_contact_time_s",
              "impact_kinetic_energy_J", "peak_impact_force_N", "cycles_completed",
              "waypoints_missed", "ticks_solved", "ticks_relaxed", "ticks_fallback",
              "tick_p50_us", "tick_p99_us"]


def _fmt(v):
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, dict):
        return ", ".join(f"`{k}` {x}" for k, x in v.items()) or "none"
    return str(v)


def table(metrics: dict, label: str = "ours") -> str:
    lines = [f"| scenario | metric | paper | {label} |", "|---|---|---|---|"]
    for name, m in metrics.items():
        paper = PAPER.get(name, {})
        for k in TABLE_KEYS:
            if k in m and (m[k] is not None or k in paper):
                lines.append(f"| {name} | {k} | {paper.get(k, '')} | {_fmt(m[k])} |")
        viol = sum(m[k] for k in ("joint_position_violations", "joint_velocity_violations",
                                  "torque_violations"))
        lines.append(f"| {name} | limit violations (q, q̇, τ) | {paper.get('limit violations', '')} | {viol} |")
    return "\n".join(lines)


def in_parallel(fn, jobs: list, workers: int | None = None) -> list:
    """fn(*job) for every job, `workers` processes at once (default: one per core, at most one per
    job). For independent in-process runs: each is deterministic in a process of its own, so
    running them side by side changes no result, only the wall time. Results in job order; a
    job's exception is raised here."""
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [fn(*job) for job in jobs]
    from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        return [f.result() for f in futures]


def _run_one(name: str, out_dir: Path, duration_s, progress: bool, extra_files) -> dict:
    """One scenario in process: its metrics, log and figure (a job of run_scenarios)."""
    scn = load_scenario(name, duration_s, extra_files=extra_files)
    print(f"[paper_experiments] {name}: {scn.duration_s:.1f} s simulated", file=sys.stderr, flush=True)
    out = run(scn, progress=progress)
    metrics = evaluate(scn, out)
    (out_dir / name).mkdir(exist_ok=True)
    save_log(out_dir / name / "log.npz", scn, out["log"])
    figure(out_dir / f"{name}.png", scn, out)
    return metrics


def run_scenarios(names, out_dir: Path, duration_s=None, progress=True, extra_files=(), workers=None) -> dict:
    """The scenarios in process, side by side on the machine's cores (in_parallel)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results = in_parallel(_run_one, [(n, out_dir, duration_s, progress, tuple(extra_files)) for n in names], workers)
    metrics = dict(zip(names, results))
    (out_dir / "metrics.json").write_text(json.dumps({"scenarios": metrics}, indent=2))
    (out_dir / "table.md").write_text(table(metrics) + "\n")
    return metrics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--scenario", action="append", choices=SCENARIOS,
                    help="scenario to run (repeatable; default: all five)")
    ap.add_argument("--duration", type=float, default=None, help="override the simulated duration [s]")
    ap.add_argument("--params", action="append", default=[], help="extra YAML on top of the scenario")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    a = ap.parse_args(argv)
    metrics = run_scenarios(a.scenario or SCENARIOS, a.out, a.duration, not a.quiet, a.params)
    print(table(metrics))
    print(f"\nwrote {a.out}/metrics.json, figures and logs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
