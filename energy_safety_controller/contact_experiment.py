"""contact_experiment: an unseen hand hit in transit and clamped at the pick, with the plant not
the model (payload, masses, friction), in process. Each reaction against today's controller
(contact.enabled false), judged from PyBullet's contact force on the hand; and free motion with
the same mismatch, where any detection is false."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .body_regions import presets  # noqa: E402
from .experiments import _fmt, load_scenario  # noqa: E402
from .metrics import contact_metrics  # noqa: E402
from .params import replace_block  # noqa: E402
from .simulation import run  # noqa: E402

SCENARIOS = ("unseen_hand", "clamp")
VARIANTS = {"contact off (before)": {"contact.enabled": False},
            "comply": {"contact.reaction": "comply"},
            "retract": {"contact.reaction": "retract"},
            "stop": {"contact.reaction": "stop"},
            "report only": {"contact.reaction": "report"}}
ROWS = ("detection_delay_s", "reaction_same_tick", "detected_joint", "peak_force_N",
        "force_over_20N_first_episode_s", "force_over_20N_for_good_s", "contact_episodes",
        "quasi_static_force_N", "max_joint_speed_over_limit", "force_estimate_error_median")
FREE_MOTION_S = 60.0


def run_variant(scenario: str, overrides: dict, duration_s=None, progress=False):
    scn = load_scenario(scenario, duration_s)
    scn.controller = scn.controller.replace(overrides, allow_read_only=True)
    out = run(scn, progress=progress)
    return scn, out


def judge(scn, out) -> dict:
    """contact_metrics against each unseen body's region (the first one: the hand)."""
    log = out["log"]
    name, region = scn.sim["sim.unseen_names"][0], scn.sim["sim.unseen_regions"][0]
    body = list(log["body_names"]).index(name)
    return contact_metrics(log, body, presets()[region].quasi_static_force_N,
                           out["controller"].robot.velocity_limit)


def false_positives(duration_s: float = FREE_MOTION_S, progress=True) -> dict:
    """unseen_hand's plant and task with the hand moved out of reach: every detection is false."""
    scn = load_scenario("unseen_hand", duration_s)
    scn.sim = scn.sim.replace({"sim.unseen_positions_m": [5.0, 0.0, 0.3]}, allow_read_only=True)
    out = run(scn, progress=progress)
    log = out["log"]
    r = np.abs(log["contact_residual"])
    th = np.asarray(scn.controller["contact.threshold_N_m"])
    return {"duration_s": duration_s, "ticks_in_contact": int(log["contact_active"].sum()),
            "max_residual_over_threshold": float(np.max(r / th)),
            "max_residual_N_m": np.max(r, axis=0).round(2).tolist()}


def figure(path: Path, scenario: str, runs: dict, F_qs: float) -> None:
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    t_c = None
    for label, (scn, out) in runs.items():
        log = out["log"]
        body = list(log["body_names"]).index(scn.sim["sim.unseen_names"][0])
        f = log["contact_force"][:, body]
        if t_c is None and np.any(f > 0):
            t_c = log["t"][np.argmax(f > 0)]
        ax[0].plot(log["t"], f, lw=0.9, label=f"{label}: force on the hand (plant) [N]")
        if label == "report only":
            ax[1].plot(log["t"], f, color="k", lw=0.9, label="force on the hand (plant) [N]")
            ax[1].plot(log["t"], np.linalg.norm(log["contact_force_hat"], axis=1), "--", lw=0.9,
                       label="‖F̂‖ from the joints (observer) [N]")
    for a in ax:
        a.axhline(F_qs, color="r", ls=":", label="F_qs (ISO/TS 15066, hand)")
        a.axhline(2 * F_qs, color="r", ls="--", label="2·F_qs (transient)")
        if t_c is not None:
            a.set_xlim(t_c - 0.2, t_c + 3.0)
        a.legend(fontsize=7, loc="upper right")
        a.set_ylabel("force [N]")
    ax[0].set_title(f"{scenario}: the unseen hand, each reaction (in process, plant mismatch on)")
    ax[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(metrics: dict) -> str:
    lines = []
    for scenario, by_variant in metrics.items():
        if scenario == "false_positives":
            continue
        names = list(by_variant)
        lines += [f"| {scenario} | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in ROWS:
            lines.append(f"| {k} | " + " | ".join(_fmt(by_variant[n].get(k)) for n in names) + " |")
        lines.append("")
    fp = metrics.get("false_positives")
    if fp:
        lines.append(f"Free motion with the same mismatch, {fp['duration_s']:g} s: {fp['ticks_in_contact']} ticks "
                     f"in contact (false detections); the largest |r_i|/threshold_i was "
                     f"{fp['max_residual_over_threshold']:.2f}, max |r| per joint {fp['max_residual_N_m']} N·m.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--scenario", action="append", choices=SCENARIOS, help="repeatable; default: both")
    ap.add_argument("--free-motion-s", type=float, default=FREE_MOTION_S,
                    help="duration of the false-detection run [s] (0: skip)")
    ap.add_argument("--readme", action="store_true", help="write the table into README.md (source tree)")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    metrics = {}
    for scenario in a.scenario or SCENARIOS:
        runs, metrics[scenario] = {}, {}
        for label, overrides in VARIANTS.items():
            print(f"[contact_experiment] {scenario}, {label}", file=sys.stderr, flush=True)
            runs[label] = run_variant(scenario, overrides)
            metrics[scenario][label] = judge(*runs[label])
        scn = runs[next(iter(runs))][0]
        figure(a.out / f"{scenario}.png", scenario, runs, presets()[scn.sim["sim.unseen_regions"][0]].quasi_static_force_N)
    if a.free_motion_s > 0:
        print(f"[contact_experiment] free motion with mismatch, {a.free_motion_s:g} s", file=sys.stderr, flush=True)
        metrics["false_positives"] = false_positives(a.free_motion_s)
    (a.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    text = table(metrics)
    print(text)
    if a.readme:
        readme = Path(__file__).resolve().parents[1] / "README.md"
        readme.write_text(replace_block(readme.read_text(), "contact", text))
        print(f"wrote the table into {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
