"""human_reaches_in: whole-arm against tip-only protection, same person, same plant, in process.

Every (link, segment) pair is judged in the plant (simulation.ArmJudge: coal's closest points
on PyBullet's link poses, PyBullet's Jacobians and mass matrix; the person's true motion),
never from the controller.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .experiments import _fmt, evaluate, in_parallel, limit_params, load_scenario  # noqa: E402
from .metrics import pair_energy_limits, whole_arm_metrics  # noqa: E402
from .plotting import shade_outcomes  # noqa: E402
from .simulation import run  # noqa: E402

SCENARIO = "human_reaches_in"
TIP_LINKS = ["lwr_ee"]
VARIANTS = {"whole_arm": {}, "tip_only": {"safety.links": TIP_LINKS}}


def run_variant(variant: str, duration_s=None, progress=True, scenario=SCENARIO) -> tuple:
    scn = load_scenario(scenario, duration_s)
    if VARIANTS[variant]:
        scn.controller = scn.controller.replace(VARIANTS[variant], allow_read_only=True)
    out = run(scn, progress=progress)
    m = evaluate(scn, out)
    m["whole_arm"] = whole_arm_metrics(out["log"], limit_params(scn.controller))
    m["duration_s"] = scn.duration_s
    return scn, out, m


def worst_pair_figure(path, title, log, limit) -> str:
    """S against E_limit(d) of the pair that came closest to its limit, named."""
    E = pair_energy_limits(log["distance"], limit, log["pair_E_safe"])
    with np.errstate(invalid="ignore"):
        margin = np.where(np.isfinite(E), log["indicator"] - E, -np.inf)
    k = int(np.argmax(np.max(margin, axis=0)))
    name = str(log["pair_names"][k])
    t = log["t"]
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    Ek = np.where(np.isfinite(E[:, k]), E[:, k], np.nan)
    ax[0].plot(t, log["indicator"][:, k], label=f"S, {name} (plant) [J]")
    ax[0].plot(t, log["robot_indicator"][:, k], lw=0.8, label="S from the arm's own motion [J]")
    ax[0].plot(t, Ek, "--", label="E_limit(d) of its body region [J]")
    ax[0].set_ylabel("energy [J]")
    ax[0].set_title(title)
    shade_outcomes(ax, t, log["outcome"])
    ax[0].legend(loc="upper right", fontsize=8)
    d = np.where(np.isfinite(log["distance"][:, k]), log["distance"][:, k], np.nan)
    ax[1].plot(t, d, label=f"d, {name} [m]")
    ax[1].axhline(limit.d_safe_m, color="g", ls=":", label="d_safe")
    ax[1].axhline(limit.d_max_m, color="r", ls=":", label="d_max")
    ax[1].set_ylabel("distance [m]")
    ax[1].set_xlabel("t [s]")
    ax[1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return name


def distance_map_figure(path, title, log, limit) -> None:
    """Closest distance over time for every link × segment pair (white: beyond d_max)."""
    D = np.where(np.isfinite(log["distance"]) & (log["distance"] <= limit.d_max_m), log["distance"], np.nan)
    t = log["t"]
    fig, ax = plt.subplots(figsize=(11, 9))
    im = ax.imshow(D.T, aspect="auto", origin="lower", extent=[t[0], t[-1], -0.5, D.shape[1] - 0.5],
                   cmap="viridis_r", vmin=min(0.0, float(np.nanmin(D)) if np.isfinite(D).any() else 0.0),
                   vmax=limit.d_max_m, interpolation="nearest")
    names = [str(n) for n in log["pair_names"]]
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names, fontsize=4)
    ax.set_xlabel("t [s]")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label="closest distance [m] (plant)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def region_bar_figure(path, metrics: dict) -> None:
    """Contact energy per body region against the region's limit, one bar per variant."""
    regions = sorted({r for m in metrics.values() for r in m["whole_arm"]["per_region"]})
    x = np.arange(len(regions))
    fig, ax = plt.subplots(figsize=(10, 5))
    w = 0.8 / (len(metrics) + 1)
    limits = [next(m["whole_arm"]["per_region"][r]["energy_limit_J"] for m in metrics.values()
                   if r in m["whole_arm"]["per_region"]) for r in regions]
    ax.bar(x, limits, w, color="lightgrey", edgecolor="k", label="region limit E = F²/2K")
    for i, (variant, m) in enumerate(metrics.items()):
        pr = m["whole_arm"]["per_region"]
        vals = [(pr.get(r, {}).get("max_contact_energy_J") or 0.0) for r in regions]
        ax.bar(x + (i + 1) * w, vals, w, label=f"{variant}: S one step before contact")
    ax.set_xticks(x + 0.4 - w / 2)
    ax.set_xticklabels(regions, rotation=30, ha="right")
    ax.set_ylabel("energy [J]")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend(fontsize=8)
    ax.set_title(f"{SCENARIO}: contact energy per body region (plant)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


COMPARE_KEYS = ["max_energy_excess_solved_J", "ticks_in_excess_solved", "max_energy_excess_yielding_J",
                "max_robot_share_excess_yielding_J", "yielding_speed_growth_m_s", "max_energy_excess_relaxed_J",
                "ticks_in_excess_relaxed", "max_robot_share_excess_relaxed_J", "relaxed_pairs",
                "max_energy_excess_not_applied_J", "max_robot_share_excess_not_applied_J", "resume_delay_s"]


def comparison_table(metrics: dict) -> str:
    variants = list(metrics)
    lines = ["| metric | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for k in COMPARE_KEYS:
        lines.append(f"| {k} | " + " | ".join(_fmt(metrics[v]["whole_arm"].get(k)) for v in variants) + " |")
    for k in ("ticks_solved", "ticks_yielding", "ticks_relaxed", "ticks_fallback", "ticks_without_telemetry",
              "ticks_not_applied", "periods_missed_fraction", "tick_p50_us", "tick_p99_us"):
        lines.append(f"| {k} | " + " | ".join(_fmt(metrics[v].get(k)) for v in variants) + " |")
    regions = sorted({r for m in metrics.values() for r in m["whole_arm"]["per_region"]})
    for r in regions:
        lim = next(m["whole_arm"]["per_region"][r]["energy_limit_J"] for m in metrics.values())
        for key, label in (("peak_contact_force_N", "peak contact force [N]"),
                           ("max_contact_energy_J", f"contact energy [J] (limit {lim:.3g})")):
            lines.append(f"| {r}: {label} | " + " | ".join(
                _fmt(metrics[v]["whole_arm"]["per_region"].get(r, {}).get(key)) for v in variants) + " |")
    return "\n".join(lines)


def ros_variant(out_dir: Path, duration_s=None) -> dict:
    """The whole-arm variant through bringup (lockstep, separate processes, a bag), measured from
    the bag in a PyBullet replica (bag_io.arm_log)."""
    import subprocess  # noqa: PLC0415
    from .bag_io import arm_log, fresh_bag, read_run  # noqa: PLC0415
    bag = fresh_bag(out_dir / f"{SCENARIO}_bag", "human_experiment")
    cmd = [sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", SCENARIO,
           "--bag", str(bag)] + (["--duration", str(duration_s)] if duration_s else [])
    print(f"[human_experiment] ROS run: {' '.join(cmd[2:])}", file=sys.stderr, flush=True)
    if subprocess.run(cmd).returncode != 0:
        raise RuntimeError("bringup failed")
    scn = load_scenario(SCENARIO, duration_s)
    run_ = read_run(bag)
    log = arm_log(run_, scn.controller, scn.sim, until_s=scn.duration_s)
    ticks = np.array([s["tick_time_us"] for s in run_["solver"]]) if run_["solver"] else np.zeros(1)
    counts = {name: int(np.sum(log["outcome"] == code)) for name, code in
              (("solved", 0), ("yielding", 4), ("relaxed", 1), ("fallback", 2), ("without_telemetry", -1))}
    return {"whole_arm": whole_arm_metrics(log, limit_params(scn.controller)), "duration_s": scn.duration_s,
            **{f"ticks_{k}": v for k, v in counts.items()},
            "tick_p50_us": float(np.percentile(ticks, 50)), "tick_p99_us": float(np.percentile(ticks, 99))}


def composed_variant(out_dir: Path, realtime: bool, duration_s=None) -> dict:
    """The whole-arm variant in the robot's process (bringup --composed: control_node, the person
    from human_node over DDS), fast or at 1 kHz against the wall clock, judged from its plant
    log in a PyBullet replica (bag_io.arm_log), every state."""
    import time  # noqa: PLC0415
    from .bag_io import arm_log  # noqa: PLC0415
    from .report import bringup_composed  # noqa: PLC0415
    from .run_log import load_run  # noqa: PLC0415
    path = bringup_composed(SCENARIO, out_dir, realtime, duration_s, who="human_experiment")
    scn = load_scenario(SCENARIO, duration_s)
    run_ = load_run(path)
    t0 = time.monotonic()
    log = arm_log(run_, scn.controller, scn.sim, until_s=scn.duration_s, workers=2)
    print(f"[human_experiment] judged {len(log['t'])} states in {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    counts = {name: int(np.sum(log["outcome"] == code)) for name, code in
              (("solved", 0), ("yielding", 4), ("relaxed", 1), ("fallback", 2), ("without_telemetry", -1),
               ("not_applied", 3))}
    ex = np.asarray(run_["exec_s"], float) * 1e6
    ex = ex[np.isfinite(ex)]
    kinds = np.asarray(run_["kind"])
    return {"whole_arm": whole_arm_metrics(log, limit_params(scn.controller)), "duration_s": scn.duration_s,
            **{f"ticks_{k}": v for k, v in counts.items()},
            "periods_missed_fraction": float(np.mean(kinds != "commanded")) if len(kinds) else None,
            "tick_p50_us": float(np.percentile(ex, 50)), "tick_p99_us": float(np.percentile(ex, 99))}


def _variant_job(variant: str, out_dir: Path, duration_s, progress: bool) -> dict:
    """One in-process variant: its metrics and figures (a job of run_comparison)."""
    print(f"[human_experiment] {SCENARIO}, {variant}", file=sys.stderr, flush=True)
    scn, out, m = run_variant(variant, duration_s, progress)
    lim = limit_params(scn.controller)
    m["whole_arm"]["worst_pair"] = worst_pair_figure(
        out_dir / f"{SCENARIO}_{variant}_worst_pair.png",
        f"{SCENARIO}, {variant} protection: worst pair, plant", out["log"], lim)
    distance_map_figure(out_dir / f"{SCENARIO}_{variant}_distances.png",
                        f"{SCENARIO}, {variant}: closest distance per link × segment", out["log"], lim)
    return m


def run_comparison(out_dir: Path, duration_s=None, progress=True, ros=False, composed=False) -> dict:
    """The in-process variants side by side on the machine's cores (experiments.in_parallel), then
    the composed runs one at a time (the 1 kHz one must have the machine to itself)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = dict(zip(VARIANTS, in_parallel(_variant_job, [(v, out_dir, duration_s, progress) for v in VARIANTS])))
    if composed:
        metrics["whole_arm_fast"] = composed_variant(out_dir, False, duration_s)
        metrics["whole_arm_1khz"] = composed_variant(out_dir, True, duration_s)
    if ros:
        metrics["whole_arm_ros"] = ros_variant(out_dir, duration_s)
    region_bar_figure(out_dir / f"{SCENARIO}_regions.png", metrics)
    (out_dir / f"{SCENARIO}_metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    (out_dir / f"{SCENARIO}_table.md").write_text(comparison_table(metrics) + "\n")
    return metrics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="human_experiment", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--duration", type=float, default=None, help="override the simulated duration [s]")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--reuse", action="store_true", help="re-tabulate DIR's existing metrics instead of running")
    ap.add_argument("--ros", action="store_true", help="also run whole-arm through bringup (DDS lockstep, bag) and measure the bag")
    ap.add_argument("--composed", action="store_true",
                    help="also run whole-arm in the robot's process (control_node), fast and at 1 kHz real time")
    ap.add_argument("--readme", action="store_true", help="write the table into README.md (source tree)")
    a = ap.parse_args(argv)
    if a.reuse:
        metrics = json.loads((a.out / f"{SCENARIO}_metrics.json").read_text())
    else:
        metrics = run_comparison(a.out, a.duration, not a.quiet, a.ros, a.composed)
    table = comparison_table(metrics)
    print(table)
    if a.readme:
        from .params import replace_block  # noqa: PLC0415
        readme = Path(__file__).resolve().parents[1] / "README.md"
        note = (f"Measured by `human_experiment` ({SCENARIO}, {metrics['whole_arm'].get('duration_s', '')} s; "
                "plant-side judge): `whole_arm` and `tip_only` in process; `whole_arm_fast` and `whole_arm_1khz` in "
                "the robot's process (control_node via bringup --composed, the person from human_node over DDS; "
                "fast, and at 1 kHz against the wall clock), their plant logs replayed into a PyBullet replica; "
                "`whole_arm_ros`, if present, through the DDS lockstep path (a bag). The fast run is not the "
                "in-process one: its robot time runs ahead of human_node, which stamps on the /clock the node "
                "publishes at 100 Hz wall, so the person's samples reach the tracker late and its margins grow — "
                "hence its relaxed ticks and their excess, measured against the published motion; moving inputs "
                "over DDS need real time (the 1 kHz column) or the DDS lockstep path. Every tick is judged: "
                "solved ticks by S (the relative approach); yielding ticks (the person's own approach exceeds "
                "E_limit) by S at the other pairs, and at the yielding pairs by the arm's share of S and by how much "
                "its own approach speed along the true normal grew in one tick beyond the brake law's decay "
                "(`yielding_speed_growth_m_s`; the controller applies the decay along its 30 Hz tracker's normal, "
                "which is not the true one); relaxed ticks by the arm's share at every pair whose row held, the "
                "relaxed rows counted per pair (`relaxed_pairs`). Relaxed here mostly for the input's own faults "
                "(keypoints beyond their bounds, more pairs than rows). The held and braked steps of the 1 kHz "
                "run (`ticks_not_applied`: no tick's answer, so nothing says which pairs yield) by the arm's share "
                "of S (`max_robot_share_excess_not_applied_J`); S itself on them "
                "(`max_energy_excess_not_applied_J`) includes the person's own approach, the hand pushing into "
                "an arm that brakes.")
        readme.write_text(replace_block(readme.read_text(), SCENARIO, note + "\n\n" + table))
        print(f"wrote the table into {readme}")
    print(f"\nwrote {a.out}/{SCENARIO}_*.png, _metrics.json, _table.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
