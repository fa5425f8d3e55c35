"""contact_experiment: an unseen hand hit in transit and clamped at the pick, with the plant not
the model (payload, masses, friction), and human_reaches_in's person (seen), in process. Each
reaction against the controller without contact detection (contact.enabled false), judged from
PyBullet's contact force on the hand; randomised contacts on the held arm; and free motion with
the mismatch, where any detection is false."""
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
from .contact import ISOLATE_RATIO  # noqa: E402
from .experiments import _fmt, in_parallel, load_scenario  # noqa: E402
from .metrics import contact_metrics  # noqa: E402
from .params import replace_block  # noqa: E402
from .simulation import run  # noqa: E402

SCENARIOS = ("unseen_hand", "clamp", "human_reaches_in")
# the body each is judged on and its region: the unseen hand, or the scripted person's right hand
# (seen by perception; its capsules are kinematic, infinitely strong: they push into the arm)
JUDGED_BODY = {"unseen_hand": ("hand", "hand_fingers"), "clamp": ("hand", "hand_fingers"),
               "human_reaches_in": ("r_hand", "hand_fingers")}
VARIANTS = {"contact off (before)": {"contact.enabled": False},
            "comply": {"contact.reaction": "comply"},
            "retract": {"contact.reaction": "retract"},
            "stop": {"contact.reaction": "stop"},
            "report only": {"contact.reaction": "report"}}
ROWS = ("detection_delay_s", "reaction_same_tick", "detected_joint", "peak_force_N",
        "force_over_20N_first_episode_s", "force_over_20N_for_good_s", "contact_episodes",
        "quasi_static_force_N", "max_joint_speed_over_limit", "force_estimate_error_median")
FREE_MOTION_S = 60.0


NO_MISMATCH = {"sim.payload_kg": 0.0, "sim.link_mass_scale": [], "sim.viscous_friction_N_m_s_rad": [],
               "sim.coulomb_friction_N_m": []}   # the plant as the controller's model


def run_variant(scenario: str, overrides: dict, duration_s=None, progress=False, sim_overrides=None):
    scn = load_scenario(scenario, duration_s)
    scn.controller = scn.controller.replace(overrides, allow_read_only=True)
    if sim_overrides:
        scn.sim = scn.sim.replace(sim_overrides, allow_read_only=True)
    out = run(scn, progress=progress)
    return scn, out


def judge(scn, out) -> dict:
    """contact_metrics on the scenario's judged body, against its region's F_qs."""
    log = out["log"]
    name, region = JUDGED_BODY[scn.name]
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


FIGURE_KEYS = ("t", "contact_force", "contact_force_hat", "body_names")   # what `figure` reads of a run's log


def _variant_job(scenario: str, label: str):
    """One reaction variant in process: (its metrics, the log's columns the figure needs)."""
    print(f"[contact_experiment] {scenario}, {label}", file=sys.stderr, flush=True)
    scn, out = run_variant(scenario, VARIANTS[label])
    return judge(scn, out), {k: out["log"][k] for k in FIGURE_KEYS}


def figure(path: Path, scenario: str, runs: dict, F_qs: float) -> None:
    """`runs`: label → the run's log (FIGURE_KEYS at least)."""
    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    t_c = None
    for label, log in runs.items():
        body = list(log["body_names"]).index(JUDGED_BODY[scenario][0])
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
    ax[0].set_title(f"{scenario}: force on the hand, each reaction (in process)")
    ax[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(metrics: dict) -> str:
    lines = []
    for scenario, by_variant in metrics.items():
        if scenario in ("false_positives", "randomised_contacts"):
            continue
        names = list(by_variant)
        lines += [f"| {scenario} | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in ROWS:
            lines.append(f"| {k} | " + " | ".join(_fmt(by_variant[n].get(k)) for n in names) + " |")
        lines.append("")
    rc = metrics.get("randomised_contacts")
    if rc:
        lines.append(f"Randomised contacts on the held arm ({rc['cases']}, seed 1; 30–150 N on links 2 to the tool, "
                     f"ramped in over 20–100 ms; `randomised_contacts`): {rc['detected']} detected "
                     f"(median delay from the force's onset {rc['delay_median_s'] * 1e3:.0f} ms, the ramp included; "
                     f"missed: {rc['missed_links']}), the link isolated right in {rc['isolated_right']} of them "
                     f"({rc['isolated_right_fraction']:.0%}; per link, right/detected: {rc['per_link']}); "
                     f"of the {rc['observable']} whose push puts torque on the link's own joint (over "
                     f"{ISOLATE_RATIO:g} of its threshold; otherwise no joint torque tells the link from the one "
                     f"before it), {rc['isolated_right_observable']} right "
                     f"({rc['isolated_right_observable'] / max(rc['observable'], 1):.0%}), "
                     f"median ‖F̂ − F‖/‖F‖ {rc['force_error_median']:.2f} ({rc['force_error_wrench_median']:.2f} "
                     f"where r fixes the wrench).")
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
    ap.add_argument("--random-contacts", type=int, default=60, help="randomised contacts on the held arm (0: skip)")
    ap.add_argument("--readme", action="store_true", help="write the table into README.md (source tree)")
    ap.add_argument("--from-json", type=Path, help="no runs: the table (and README) from a saved metrics.json")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.from_json:
        return _write(json.loads(a.from_json.read_text()), a.readme)
    # every run is an independent in-process run: side by side on the machine's cores
    scenarios = a.scenario or SCENARIOS
    jobs = [(_variant_job, (scenario, label)) for scenario in scenarios for label in VARIANTS]
    if a.random_contacts > 0:
        jobs.append((_random_contacts_job, (a.random_contacts,)))
    if a.free_motion_s > 0:
        jobs.append((_false_positives_job, (a.free_motion_s,)))
    results = in_parallel(_call, jobs)
    metrics = {}
    for scenario in scenarios:
        metrics[scenario], runs = {}, {}
        for label in VARIANTS:
            metrics[scenario][label], runs[label] = results.pop(0)
        figure(a.out / f"{scenario}.png", scenario, runs, presets()[JUDGED_BODY[scenario][1]].quasi_static_force_N)
    if a.random_contacts > 0:
        metrics["randomised_contacts"] = results.pop(0)
    if a.free_motion_s > 0:
        metrics["false_positives"] = results.pop(0)
    (a.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return _write(metrics, a.readme)


def _call(fn, args):
    return fn(*args)


def _random_contacts_job(n: int) -> dict:
    print(f"[contact_experiment] {n} randomised contacts", file=sys.stderr, flush=True)
    return summarise_cases(randomised_contacts(n, seed=1))


def _false_positives_job(duration_s: float) -> dict:
    print(f"[contact_experiment] free motion with mismatch, {duration_s:g} s", file=sys.stderr, flush=True)
    return false_positives(duration_s, progress=False)


def _write(metrics: dict, readme_too: bool) -> int:
    text = table(metrics)
    print(text)
    if readme_too:
        readme = Path(__file__).resolve().parents[1] / "README.md"
        readme.write_text(replace_block(readme.read_text(), "contact", text))
        print(f"wrote the table into {readme}")
    return 0



CASE_LINKS = ("lwr_link_2", "lwr_link_3", "lwr_link_4", "lwr_link_5", "lwr_link_6", "lwr_link_7", "lwr_tool")


def randomised_contacts(n: int, seed: int = 0, settle_s: float = 0.2, press_s: float = 0.4) -> list[dict]:
    """n seeded contacts on the held arm (unseen_hand's plant mismatch, reaction 'report'): a force
    of 30–150 N, applied by PyBullet at a random point of a random link's collision cylinder,
    inward with up to 0.3 of it tangential (a friction cone), ramped in over 20–100 ms (the
    approach). Per case: detection delay, the link isolated at the end against the true one, and
    ‖F̂ − F‖/‖F‖ there. The truth is the force applied, never the controller's view."""
    import pybullet as pb  # noqa: PLC0415

    from .controller import SafetyController  # noqa: PLC0415
    from .plant import make_plant  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    scn = load_scenario("unseen_hand", 1.0)
    sim = scn.sim.replace({"sim.unseen_positions_m": [5.0, 0.0, 0.3]}, allow_read_only=True)
    cfg = scn.controller.replace({"contact.reaction": "report"})
    dt = cfg["control_period_s"]
    out = []
    for case in range(n):
        plant, ctrl = make_plant(sim, cfg), SafetyController(cfg)
        try:
            link = CASE_LINKS[rng.integers(len(CASE_LINKS))]
            li = plant.link_index[link]
            shape = pb.getCollisionShapeData(plant.robot, li, physicsClientId=plant.client)[0]
            length, radius = shape[3][0], shape[3][1]   # a cylinder along z of its collision frame
            theta, z = rng.uniform(0, 2 * np.pi), rng.uniform(-0.45, 0.45) * length
            radial = np.array([np.cos(theta), np.sin(theta), 0.0])
            tangent = np.cross([0.0, 0.0, 1.0], radial) * rng.uniform(-0.3, 0.3) + [0, 0, rng.uniform(-0.3, 0.3)]
            local_point = radius * radial + [0.0, 0.0, z]
            local_force = -radial + tangent
            local_force *= rng.uniform(30.0, 150.0) / np.linalg.norm(local_force)
            ramp_s = rng.uniform(0.02, 0.1)
            s = plant.state()
            steps_settle, steps = int(settle_s / dt), int((settle_s + press_s) / dt)
            onset, tel, early = None, None, False
            for k in range(steps):
                if k == 0:
                    ctrl.compute(s.t_s, s.q, s.qd, s.tau_applied)
                    ctrl.set_target_pose(ctrl.robot.frame_kinematics(ctrl.task_frame).position,
                                         ctrl.robot.frame_kinematics(ctrl.task_frame).rotation)
                tau, tel = ctrl.compute(s.t_s, s.q, s.qd, s.tau_applied)
                early |= k <= steps_settle and tel.contact.active
                if onset is None and k > steps_settle and tel.contact.active:
                    onset = (k - steps_settle - 1) * dt
                if k >= steps_settle:
                    origin, R = plant.collision_frame(link)
                    world_point, force = origin + R @ local_point, R @ local_force
                    force = force * min(1.0, (k - steps_settle + 1) * dt / ramp_s)
                    pb.applyExternalForce(plant.robot, li, force.tolist(), world_point.tolist(), pb.WORLD_FRAME,
                                          physicsClientId=plant.client)
                s = plant.step(tau)
            truth = 7 if link == "lwr_tool" else int(link.rsplit("_", 1)[1])   # the joint that moves it
            own = own_joint_torque(plant, truth, world_point, force)
            c = tel.contact
            out.append({"link": link, "force_N": float(np.linalg.norm(force)), "ramp_s": ramp_s,
                        "detected_before_the_force": early,
                        "detected": onset is not None, "delay_s": onset,
                        "isolated_joint": c.joint + 1, "true_joint": truth,
                        "isolated_right": c.joint + 1 == truth,
                        "own_joint_torque_N_m": own,
                        "observable": abs(own) > ISOLATE_RATIO * cfg["contact.threshold_N_m"][truth - 1],
                        "force_error": float(np.linalg.norm(c.force_N - force) / np.linalg.norm(force))
                        if c.active else None, "method": c.method})
        finally:
            plant.close()
    return out


def own_joint_torque(plant, joint: int, point, force) -> float:
    """The torque [N·m] a force at a world point puts on joint `joint` (1-based), from the plant's
    own kinematics: none for a push through the joint's axis, and then no joint torque tells that
    joint's link from the one before."""
    o, axis = plant.joint_axis(joint - 1)
    return float(np.cross(np.asarray(point) - o, force) @ axis)


def summarise_cases(cases: list[dict]) -> dict:
    det = [c for c in cases if c["detected"]]
    obs = [c for c in det if c["observable"]]
    per_link = {}
    for c in cases:
        right, n = per_link.get(c["link"], (0, 0))
        per_link[c["link"]] = (right + c["isolated_right"], n + c["detected"])
    err = [c["force_error"] for c in det if c["force_error"] is not None]
    wrench = [c["force_error"] for c in det if c["method"] == "wrench" and c["force_error"] is not None]
    return {"cases": len(cases), "detected": len(det),
            "detected_before_the_force": sum(c["detected_before_the_force"] for c in cases),
            "delay_median_s": float(np.median([c["delay_s"] for c in det])) if det else None,
            "missed_links": sorted({c["link"] for c in cases if not c["detected"]}),
            "isolated_right": sum(c["isolated_right"] for c in det),
            "isolated_right_fraction": sum(c["isolated_right"] for c in det) / max(len(det), 1),
            # the link's own joint feels the push: the link is observable from the joints at all
            "observable": len(obs), "isolated_right_observable": sum(c["isolated_right"] for c in obs),
            "per_link": {k: f"{r}/{n}" for k, (r, n) in sorted(per_link.items())},
            "force_error_median": float(np.median(err)) if err else None,
            "force_error_wrench_median": float(np.median(wrench)) if wrench else None}


def plant_log_contact(run: dict) -> dict:
    """A control_node plant log (run_log.load_run) in contact_metrics' shape: its row p holds the
    state at t_p and the tick computed at that state, so the tick's columns move one row down
    (contact_metrics: row j's tick ran at the state of row j − 1)."""
    view = np.asarray(run["contact_view"], float)
    nj = view.shape[1] - 5
    shift = (lambda a, fill: np.concatenate([np.full((1,) + a.shape[1:], fill), a[:-1]]))
    outcome = np.array([s["outcome"] for s in run["solver"]], float)
    return {"t": np.asarray(run["t"]), "contact_force": np.asarray(run["contact_force"]),
            "qd": np.asarray(run["qd"]), "outcome": shift(np.nan_to_num(outcome, nan=-1).astype(int), -1),
            "contact_active": shift(np.nan_to_num(view[:, nj]) > 0.5, False),
            "contact_joint": shift(np.nan_to_num(view[:, nj + 1], nan=-1).astype(int), -1),
            "contact_force_hat": shift(view[:, nj + 2:], np.nan)}


if __name__ == "__main__":
    sys.exit(main())
