"""Read a run back from a rosbag2 bag (rosbags) and measure it in a PyBullet replica of the plant."""
from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from .controller import trajectory_from_config
from .failsafe import brake_decay
from .metrics import ApproachRecord, pair_energy, rotation_error
from .obstacle_motion import interpolate_samples
from .params import Config, answered_stamp_ns
from .run_log import pad_rows
from .safety import EnergyLimitParams
from .plant import make_plant
from .simulation import PlantProbe, safety_probes

NOT_APPLIED = 3   # log outcome: the step applied another torque than this tick's answer (real time:
#                   the sim held an older command or braked), so the state is not that tick's result


def _pair_rows(msg) -> dict:
    """One ~/energy message: its pair names and one array per field (telemetry_messages.ENERGY_FIELDS)."""
    dims = msg.layout.dim
    names = [n for n in dims[0].label.split(";") if n]
    fields = dims[1].label.split(",")
    data = np.asarray(msg.data, float).reshape(len(names), len(fields))
    return {"pairs": names, **{f: data[:, i] for i, f in enumerate(fields)}}


def _led_to(c: np.ndarray, effort: np.ndarray) -> bool:
    """Whether the command c led to a state whose applied torque is `effort` (clip(c), exactly)."""
    return len(c) == len(effort) and bool(np.all((c == effort) | ((np.abs(c) > np.abs(effort))
                                                                  & (np.sign(c) == np.sign(effort)))))


def first_labelled(labels) -> dict:
    """stamp [ns] of a state → the index of the first command labelled as answering it."""
    first = {}
    for j, ns in enumerate(labels):
        if ns is not None:
            first.setdefault(ns, j)
    return first


def match_commands(state_ns, efforts, cmds, labels, window: int = 20) -> np.ndarray:
    """τ_cmd per state: the command applied in the step from it (NaN: none, or the sim held or
    braked). The state after step k carries clip(τ_cmd,k) as effort. A command labelled with the
    state's stamp whose values give that effort is it; otherwise the next of the next `window`
    commands in the stream (receive order) that gives it (unlabelled commands). The label comes
    first: a recorder that matched the command topic before /joint_states has commands for states
    it never saw ahead of the stream, and the window alone never reached past them."""
    nj = len(efforts[0]) if efforts else 0
    first = first_labelled(labels)
    tau_cmd = np.full((len(state_ns), nj), np.nan)
    ci = 0
    for k in range(len(state_ns) - 1):
        e = efforts[k + 1]
        j = first.get(state_ns[k])
        if j is not None and _led_to(cmds[j], e):
            tau_cmd[k], ci = cmds[j], max(ci, j + 1)
            continue
        for j in range(ci, min(ci + window, len(cmds))):
            if _led_to(cmds[j], e):
                tau_cmd[k], ci = cmds[j], j + 1
                break
    return tau_cmd


def read_run(bag: Path) -> dict:
    """Arrays from the bag: states (deduplicated by stamp), commands, obstacle points, contacts."""
    store = get_typestore(Stores.ROS2_JAZZY)
    states, cmds, obstacles, contacts, energy, solver, params = {}, [], [], [], [], [], []
    keypoints, link_contacts = [], []
    labels = []    # per command: the stamp [ns] it answers (None: unlabelled)
    with AnyReader([Path(bag)], default_typestore=store) as reader:
        for conn, t_rx, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/joint_states":
                t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                states.setdefault(round(t * 1e9), (t, list(msg.name), np.array(msg.position),
                                                   np.array(msg.velocity), np.array(msg.effort), t_rx))
            elif conn.topic == "/effort_controller/commands":
                cmds.append((t_rx, np.array(msg.data)))
                labels.append(answered_stamp_ns(msg.layout.dim))
            elif conn.msgtype == "geometry_msgs/msg/PointStamped":
                obstacles.append((conn.topic, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                  np.array([msg.point.x, msg.point.y, msg.point.z])))
            elif conn.msgtype == "geometry_msgs/msg/PoseArray" and not conn.topic.startswith("/sim_node"):
                keypoints.append((conn.topic, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                                  np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])))
            elif conn.topic == "/sim_node/link_contacts":
                dims = msg.layout.dim
                link_contacts.append(np.array(msg.data).reshape(dims[0].size, dims[1].size) if len(dims) == 2
                                     else np.zeros((0, 0)))
            elif conn.topic == "/sim_node/contact_forces":
                contacts.append(np.array(msg.data))
            elif conn.topic == "/controller_node/energy":
                energy.append(_pair_rows(msg))
            elif conn.topic == "/parameter_events" and msg.node.lstrip("/") == "controller_node":
                changed = {p.name: _parameter_value(p.value) for p in list(msg.new_parameters) + list(msg.changed_parameters)}
                params.append((msg.stamp.sec + msg.stamp.nanosec * 1e-9, changed))
            elif conn.topic == "/controller_node/solver":
                fields = msg.layout.dim[1].label.split(",")
                solver.append(dict(zip(fields, msg.data)))
    keys = sorted(states)
    if not keys:
        raise ValueError(f"{bag}: no /joint_states")
    t = np.array([states[k][0] for k in keys])
    # Float64MultiArray has no stamp, and receive order across topics is not publication order:
    # commands are paired with states by their label and the effort they led to (match_commands)
    tau_cmd = match_commands(keys, [states[k][4] for k in keys], [c for _, c in cmds], labels)
    answers = {ns: cmds[j][1] for ns, j in first_labelled(labels).items()}   # stamp [ns] -> its first answer
    return {"t": t, "names": states[keys[0]][1], "q": np.array([states[k][2] for k in keys]),
            "qd": np.array([states[k][3] for k in keys]), "tau": np.array([states[k][4] for k in keys]),
            "tau_cmd": tau_cmd, "commands_recorded": len(cmds), "obstacles": obstacles,
            # the person's bodies appear with the first keypoint frame: pad the rows before it
            "contact_force": pad_rows(contacts) if contacts else np.zeros((len(t), 1)),
            "energy_telemetry": energy, "solver": solver, "parameter_events": params,
            "keypoints": keypoints, "link_contacts": link_contacts, "answers": answers}


def _pair_flags(energy: list, pair_names: list, t: np.ndarray, dt: float):
    """(yielding, slack, position margin δp) per state and judged pair from the ~/energy
    telemetry of the tick at t − δt (False, 0 and inf where the tick's telemetry lists no such
    pair or none was recorded)."""
    index = {n: k for k, n in enumerate(pair_names)}
    by_tick = {round(float(e["t_s"][0]) * 1e9): e for e in energy if len(e.get("t_s", ()))}
    shape = (len(t), len(pair_names))
    yielding, slack, margin = np.zeros(shape, bool), np.zeros(shape), np.full(shape, np.inf)
    for i, ti in enumerate(t):
        e = by_tick.get(round((ti - dt) * 1e9))
        if e is None:
            continue
        margins = e.get("position_margin_m", np.full(len(e["pairs"]), np.inf))   # bags before it was published
        for name, y, s, dp in zip(e["pairs"], e["yielding"], e["slack_J"], margins):
            k = index.get(name)
            if k is not None:
                yielding[i, k], slack[i, k], margin[i, k] = y > 0.5, s, dp
    return yielding, slack, margin


def fresh_bag(bag: Path, who: str) -> Path:
    """A run's bag directory about to be recorded: an earlier run's bag there is removed (said
    so), never in the way of rosbag2 and never measured again as if it were this run's."""
    bag = Path(bag)
    if bag.exists():
        print(f"[{who}] replacing {bag} (an earlier run's bag)", file=sys.stderr, flush=True)
        shutil.rmtree(bag)
    return bag


def mark_not_applied(outcome: np.ndarray, t: np.ndarray, tau: np.ndarray, answers: dict, dt: float,
                     torque_limit: np.ndarray) -> np.ndarray:
    """`outcome` per state (that of the tick at t − δt), with NOT_APPLIED where the torque the
    step to t applied (the state's effort: clip(τ)) is not the recorded answer to the state at
    t − δt. Lockstep never holds; in real time a late answer leaves the sim holding an older one or
    braking. A state whose answer is not in the bag keeps its outcome (a tick with no answer has
    no solver telemetry either: never solved)."""
    out = outcome.copy()
    for i, ti in enumerate(t):
        c = answers.get(round((ti - dt) * 1e9))
        if c is not None and (len(c) != len(torque_limit) or not
                              float(np.max(np.abs(np.clip(c, -torque_limit, torque_limit) - tau[i]))) <= 1e-9):
            out[i] = NOT_APPLIED
    return out


def _parameter_value(v):
    """rcl_interfaces/ParameterValue → Python (by its type field)."""
    return {1: lambda: v.bool_value, 2: lambda: v.integer_value, 3: lambda: v.double_value,
            4: lambda: v.string_value, 7: lambda: list(v.integer_array_value),
            8: lambda: list(v.double_array_value), 9: lambda: list(v.string_array_value)}.get(
        v.type, lambda: None)()


def limits_in_force(run: dict, startup: Config, t) -> list:
    """The EnergyLimitParams in force at each time of `t`: start-up values, then each recorded
    live change of the controller's safety parameters from its stamp on (None: safety off)."""
    keys = ("safety.E_safe_J", "safety.k_N", "safety.d_safe_m", "safety.d_max_m", "safety.enabled")
    events = sorted(((ts, {k: v for k, v in ch.items() if k in keys}) for ts, ch in run.get("parameter_events", [])),
                    key=lambda e: e[0])   # stable: events with one stamp keep their order
    values = {k: startup[k] for k in keys}
    out, i = [], 0
    for ti in t:
        while i < len(events) and events[i][0] <= ti:
            values.update(events[i][1])
            i += 1
        out.append(EnergyLimitParams(*(values[k] for k in keys[:4])) if values["safety.enabled"] else None)
    return out


def _samples_by_stamp(items, topic: str):
    """(stamps, values) of one topic's (topic, stamp, value) items, sorted by stamp, repeated stamps once."""
    by = {}
    for top, ts, v in items:
        if top.lstrip("/") == topic.lstrip("/"):
            by.setdefault(round(ts * 1e9), (ts, v))
    keys = sorted(by)
    return np.array([by[k][0] for k in keys]), [by[k][1] for k in keys]


def obstacle_samples(run: dict, topic: str):
    """(stamps, positions) of one obstacle topic, sorted by stamp, repeated stamps once."""
    stamps, pts = _samples_by_stamp(run["obstacles"], topic)
    return stamps, np.array(pts).reshape(-1, 3)


def _in_run(t, until_s):
    """States after the first, up to the run's end (`until_s`: its duration in sim time; after
    it a bringup is shutting down — the sim may brake without a controller — which is not the run)."""
    keep = t > t[0]
    return keep if until_s is None else keep & (t <= until_s + 1e-9)


def plant_log(run: dict, controller: Config, sim: Config, until_s: float | None = None) -> dict:
    """The in-process log format (state after each step), measured in a PyBullet replica."""
    plant = make_plant(sim, controller)
    try:
        task = PlantProbe(plant, controller["control_frame"], [0, 0, 0])
        names = run["names"]
        order = [names.index(n) for n in plant.joint_names]
        q_all, qd_all = run["q"][:, order], run["qd"][:, order]
        t_all = run["t"]
        traj = trajectory_from_config(controller)
        for j, qj in zip(plant.joints, q_all[0]):
            pb.resetJointState(plant.robot, j, qj, 0.0, physicsClientId=plant.client)
        p0, _, R0 = task.motion()
        traj.start(p0, R0, t_all[0])
        sel = _in_run(t_all, until_s)
        t, q, qd = t_all[sel], q_all[sel], qd_all[sel]
        n = len(t)
        radii = controller["obstacles.radii_m"]
        topics = controller["obstacles.topics"]
        init = np.asarray(controller["obstacles.initial_positions_m"], float).reshape(-1, 3)
        no = len(topics)
        probes = safety_probes(plant, controller)
        npairs = len(probes) * no
        dt = controller["control_period_s"]
        log = {k: np.zeros((n, 3)) for k in ("ee_position", "ee_velocity", "reference_position")}
        log.update(t=t, q=q, qd=qd, tau=run["tau"][sel][:, order],
                   distance=np.zeros((n, npairs)), indicator=np.zeros((n, npairs)), robot_share=np.zeros((n, npairs)),
                   equivalent_mass=np.zeros((n, npairs)), obstacles=np.zeros((n, no, 3)),
                   position_error=np.zeros(n), orientation_error=np.zeros(n))
        log["pair_names"] = np.array([f"{f}/{o}" for f in controller["safety.frames"]
                                      for o in controller["obstacles.names"]])
        log["tau_cmd"] = run["tau_cmd"][np.nonzero(sel)[0] - 1][:, order]  # the command that led there
        cf = run["contact_force"]
        tail = int(np.sum(t_all > t[-1])) if n else 0   # states after the run (shutdown): theirs too
        cf = cf[:len(cf) - tail] if tail else cf
        log["contact_force"] = cf[-n:] if len(cf) >= n else np.zeros((n, no))
        outcome = {round(s["t_s"] * 1e9): int(s["outcome"]) for s in run["solver"] if "t_s" in s}
        if outcome:  # the tick at t − δt led to the state at t; unknown ticks count as fallback
            log["outcome"] = mark_not_applied(np.array([outcome.get(round((ti - dt) * 1e9), 2) for ti in t]),
                                              t, log["tau"], run.get("answers", {}), dt, plant.torque_limit)
        signed = controller["safety.indicator"] == "signed"
        samples = [obstacle_samples(run, topic) for topic in topics]
        if run.get("energy_telemetry"):   # the ticks' pair flags; the tip's approach, and as the brake law carries it
            log["yielding"], log["predicted_excess"], margin = _pair_flags(run["energy_telemetry"],
                                                                           list(log["pair_names"]), t, dt)
            log["robot_speed"], log["robot_speed_before"] = np.full((n, npairs), np.nan), np.full((n, npairs), np.nan)
            log["normal_allowance_m_s"] = np.zeros((n, npairs))
            log["brake_decay"] = brake_decay(controller["brake.gain_1_s"], dt)
        centre, velocity = np.zeros((no, n, 3)), np.zeros((no, n, 3))   # every state's at once
        for j in range(no):
            if len(samples[j][0]):
                centre[j], velocity[j] = interpolate_samples(samples[j][0], samples[j][1], t)
            else:
                centre[j] = init[j] if j < len(init) else [100.0 + 10 * j, 0, 0]
        approach = ApproachRecord(n, npairs)   # the yielding judge's inputs, judged after the loop
        for i in range(n):
            for j, qj, vj in zip(plant.joints, q[i], qd[i]):
                pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)
            pe, ve, Re = task.motion()
            centres, vels = centre[:, i], velocity[:, i]
            consecutive = i > 0 and abs(t[i] - t[i - 1] - dt) <= 1e-6
            for f, probe in enumerate(probes):
                p, v, _, J, M = probe.measure(q[i], qd[i])
                for j in range(no):
                    d, vn, m_eq, S, S_share, nrm = pair_energy(p, v, J, M, centres[j], radii[j], vels[j], signed)
                    k = f * no + j
                    log["distance"][i, k], log["indicator"][i, k], log["equivalent_mass"][i, k] = d, S, m_eq
                    log["robot_share"][i, k] = S_share
                    if "robot_speed" in log and consecutive:
                        approach.add(i, k, v, J @ qd[i - 1], nrm, margin[i, k], d + radii[j])
            ref = traj.sample(t[i])
            log["ee_position"][i], log["ee_velocity"][i] = pe, ve
            log["obstacles"][i] = centres
            log["reference_position"][i] = ref.position
            log["position_error"][i] = np.linalg.norm(ref.position - pe)
            log["orientation_error"][i] = rotation_error(ref.rotation, Re)
        if "robot_speed" in log:
            approach.judge_into(log, log["brake_decay"])
        return log
    finally:
        plant.close()


def contact_log(run: dict, controller: Config, sim: Config) -> dict:
    """What metrics.contact_metrics judges, from a DDS run's bag: the plant's contact force per
    body (/sim_node/contact_forces, the bodies in the plant's order), and per state the contact
    view of the tick that led to it (~/solver: outcome, active, joint, ‖F̂‖; NaN-free rows only
    where that tick's telemetry was recorded: the others count as no contact and fallback)."""
    plant = make_plant(sim, controller)
    try:
        bodies = list(plant.bodies())
    finally:
        plant.close()
    order = [run["names"].index(n) for n in controller["joint_names"]]
    t, dt = run["t"], controller["control_period_s"]
    solver = {round(s["t_s"] * 1e9): s for s in run["solver"] if "t_s" in s}
    ticks = [solver.get(round((ti - dt) * 1e9), {}) for ti in t]
    cf = run["contact_force"]   # one row per state published, as plant_log aligns them
    force = np.zeros((len(t), max(len(bodies), cf.shape[1])))
    rows = cf[-len(t):]
    force[len(t) - len(rows):, :cf.shape[1]] = rows
    return {"t": t, "qd": run["qd"][:, order], "contact_force": force, "body_names": np.array(bodies),
            "outcome": np.array([int(s.get("outcome", 2)) for s in ticks]),
            "contact_active": np.array([bool(s.get("contact_active", 0.0)) for s in ticks]),
            "contact_joint": np.array([int(s.get("contact_joint", 0.0)) - 1 for s in ticks]),
            "contact_force_hat": np.array([[s.get("contact_force_N", math.nan)] for s in ticks])}


def keypoint_samples(run: dict, topic: str):
    """(stamps, (N, K, 3) keypoints) of a person's topic, sorted by stamp, repeated stamps once."""
    stamps, frames = _samples_by_stamp(run["keypoints"], topic)
    return stamps, np.array(frames)


def _arm_replica(run: dict, controller: Config, sim: Config, until_s):
    """A replica with the person (sized by the first complete keypoint frame), its ArmJudge, and the
    judged states (t, q, q̇ in the plant's joint order). The caller closes the plant."""
    from .controller import SafetyController  # noqa: PLC0415
    from .simulation import ArmJudge  # noqa: PLC0415
    stamps, frames = keypoint_samples(run, controller["human.topic"])
    complete = [i for i in range(len(frames)) if np.all(np.isfinite(frames[i]))]
    if not complete:
        raise ValueError(f"no complete keypoint frame on '{controller['human.topic']}' in the run")
    plant = make_plant(sim, controller, frames[complete[0]])
    try:
        judge = ArmJudge(plant, SafetyController(controller), controller, controller["safety.indicator"] == "signed")
    except Exception:
        plant.close()
        raise
    order = [run["names"].index(n) for n in plant.joint_names]
    sel = _in_run(run["t"], until_s)
    return plant, judge, (stamps, frames), sel, (run["t"][sel], run["q"][sel][:, order], run["qd"][sel][:, order])


def _arm_states(run: dict, controller: Config, sim: Config, until_s, lo: int, hi: int) -> dict:
    """ArmJudge rows (JUDGE_FIELDS) for the judged states lo..hi−1 of a run with a person, in a
    replica of its own (one per worker process)."""
    from .simulation import JUDGE_FIELDS  # noqa: PLC0415
    plant, judge, (stamps, frames), _, (t, q, qd) = _arm_replica(run, controller, sim, until_s)
    try:
        yielding, margin = run["_yielding"], run["_margin"]
        P = len(judge.pair_names)
        out = {k: np.full((hi - lo, P), np.nan) for k in JUDGE_FIELDS}
        out["distance"][:] = np.inf
        sk = controller["human.skeleton"]
        seen = [np.all(np.isfinite(frames[:, m]), axis=1) for m in range(frames.shape[1])]
        # every keypoint at every judged state, (T, keypoints, 3) each
        kps, kvs = zip(*(interpolate_samples(stamps[ok], np.ascontiguousarray(frames[ok, m]), t[lo:hi])
                         for m, ok in enumerate(seen)))
        KP, KV = np.stack(kps, axis=1), np.stack(kvs, axis=1)
        for i in range(lo, hi):
            for j, qj, vj in zip(plant.joints, q[i], qd[i]):
                pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)
            kp, kv = KP[i - lo], KV[i - lo]
            ends = [((kp[a], kv[a]), (kp[b], kv[b])) for a, b in zip(sk[::2], sk[1::2])]
            previous = (q[i - 1], qd[i - 1]) if i else None
            for key, row in zip(JUDGE_FIELDS, judge.measure(q[i], qd[i], ends, previous, yielding[i], margin[i])):
                out[key][i - lo] = row
        return out
    finally:
        plant.close()


def _arm_chunk(args):
    return _arm_states(*args)


def arm_log(run: dict, controller: Config, sim: Config, until_s: float | None = None, workers: int = 1) -> dict:
    """Whole-arm pair logs of a run with a person, measured in a PyBullet replica (ArmJudge): the
    recorded joint states, the published keypoints interpolated between their stamps
    (obstacle_motion.interpolate_samples, per keypoint), and the controller's outcome and PD
    error from its solver telemetry (the time-scaled reference lives there). Every state is
    judged; `workers` > 1 splits the states among that many processes, each with its own replica
    (the same rows: each state's judgement depends on it and the state before only)."""
    from .simulation import JUDGE_FIELDS  # noqa: PLC0415
    if controller["obstacles.names"]:
        raise ValueError("arm_log: sphere obstacles and a person together are not replayed yet")
    plant, judge, _, sel, (t, q, qd) = _arm_replica(run, controller, sim, until_s)
    order = [run["names"].index(n) for n in plant.joint_names]
    try:
        n, P = len(t), len(judge.pair_names)
        dt = controller["control_period_s"]
        log = {k: np.full((n, P), np.nan) for k in JUDGE_FIELDS[1:]}
        log.update(t=t, q=q, qd=qd, distance=np.full((n, P), np.inf),
                   pair_contact_force=np.zeros((n, P), np.float32), position_error=np.zeros(n))
        log["pair_names"] = np.array(judge.pair_names)
        log["pair_E_safe"] = judge.E_safe
        log["brake_decay"] = brake_decay(controller["brake.gain_1_s"], dt)
        log["pair_regions"] = np.array([p.region or "rigid" for _ in judge.links for p in judge.parts])
        solver = {round(s["t_s"] * 1e9): s for s in run["solver"] if "t_s" in s}
        # −1: no solver telemetry recorded for that tick (the recorder dropped it, or the
        # controller had stopped): counted apart, never as solved
        log["outcome"] = mark_not_applied(
            np.array([int(solver.get(round((ti - dt) * 1e9), {}).get("outcome", -1)) for ti in t]),
            t, run["tau"][sel][:, order], run.get("answers", {}), dt, plant.torque_limit)
        log["position_error"] = np.array([float(solver.get(round(ti * 1e9), {}).get("position_error_m", np.nan))
                                          for ti in t])
        log["yielding"], log["predicted_excess"], margin = _pair_flags(run["energy_telemetry"], judge.pair_names, t, dt)
        lc = run["link_contacts"]
        tail = int(np.sum(run["t"] > t[-1])) if n else 0   # states after the run (shutdown): theirs too
        lc = lc[:len(lc) - tail] if tail else lc
        links = [plant.link_names[k] for k in sorted(plant.link_names)]
        bodies = list(plant.bodies())
    finally:
        plant.close()
    job = dict(run, _yielding=log["yielding"], _margin=margin)
    bounds = np.linspace(0, n, max(1, int(workers)) + 1).astype(int)
    chunks = [(job, controller, sim, until_s, int(lo), int(hi)) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]
    if len(chunks) > 1:
        import multiprocessing  # noqa: PLC0415
        # spawn: the caller may have threads (rclpy, DDS) that a fork would leave locked
        with multiprocessing.get_context("spawn").Pool(len(chunks)) as pool:
            parts = pool.map(_arm_chunk, chunks)
    else:
        parts = [_arm_chunk(c) for c in chunks]
    for (_, _, _, _, lo, hi), part in zip(chunks, parts):
        for key in JUDGE_FIELDS:
            log[key][lo:hi] = part[key]
    if len(lc) >= n:
        # pair (link kl, part jp) = kl · parts + jp reads the recorded (body, link) force
        rows = np.array([bodies.index(part.name) for _ in judge.links for part in judge.parts])
        cols = np.array([links.index(link) for link in judge.links for _ in judge.parts])
        for i, arr in enumerate(lc[-n:]):
            if arr.shape == (len(bodies), len(links)):   # else: before the person's bodies were built
                log["pair_contact_force"][i] = arr[rows, cols]
    return log
