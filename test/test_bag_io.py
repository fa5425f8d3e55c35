"""The bag replay measures what the in-process run measures: same states, same obstacle samples."""
from pathlib import Path

import numpy as np

from energy_safety_controller.bag_io import match_commands, plant_log
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.obstacle_motion import interpolate_samples, obstacle_position
from energy_safety_controller.simulation import run

MOVING = Path(__file__).resolve().parent / "moving_obstacle.yaml"


def test_interpolation_is_linear_between_samples_and_held_outside():
    st = np.array([0.0, 0.01, 0.02])
    ps = np.array([[0, 0, 0], [0.01, 0, 0], [0.03, 0, 0]], float)
    p, v = interpolate_samples(st, ps, 0.015)
    assert np.allclose(p, [0.02, 0, 0]) and np.allclose(v, [2.0, 0, 0])
    p, v = interpolate_samples(st, ps, 0.5)
    assert np.allclose(p, [0.03, 0, 0]) and np.allclose(v, 0)


def test_interpolation_at_many_times_is_the_same_numbers_as_at_each():
    """The replay interpolates a keypoint at every judged state in one call: equal to the bit to
    one call per time, before, between, on and after the samples."""
    rng = np.random.default_rng(3)
    st = np.sort(rng.uniform(0.0, 1.0, 20))
    ps = rng.normal(size=(20, 3))
    ts = np.concatenate([rng.uniform(-0.2, 1.2, 300), st, [st[0] - 1e-9, st[-1] + 1e-9]])
    P, V = interpolate_samples(st, ps, ts)
    for t, p, v in zip(ts, P, V):
        p1, v1 = interpolate_samples(st, ps, float(t))
        assert np.array_equal(p, p1) and np.array_equal(v, v1), t
    before = ps.copy()
    held, still = interpolate_samples(st, ps, st[-1] + 1.0)
    held += 1.0                             # a copy: the samples are not changed through it
    assert np.array_equal(ps, before) and not np.any(still)


def test_the_replay_of_a_moving_obstacle_run_agrees_with_the_in_process_log(tmp_path):
    """A 0.5 m/s obstacle_node approach published at 100 Hz: the replay's S agrees to 1e-4 J
    with the in-process log (today's bag figures showed 12 J where the run stayed at 0.1 J)."""
    extra = MOVING
    scn = load_scenario("nearby_constrained", 4.0, extra_files=[extra])
    log = run(scn, progress=False)["log"]
    q0 = np.asarray(scn.sim["initial_positions_rad"], float)
    nj = len(q0)
    cfg = scn.obstacles[0]
    stamps = np.arange(0.0, 4.0 + 0.02, 1.0 / cfg["rate_hz"])
    recorded = {"t": np.concatenate([[0.0], log["t"]]), "names": list(scn.sim["joint_names"]),
                "q": np.vstack([q0, log["q"]]), "qd": np.vstack([np.zeros(nj), log["qd"]]),
                "tau": np.vstack([np.zeros(nj), log["tau"]]),
                "tau_cmd": np.vstack([log["tau_cmd"], np.full(nj, np.nan)]),
                "contact_force": log["contact_force"], "solver": [],
                "obstacles": [("/obstacle", ts, obstacle_position(cfg, ts)) for ts in stamps],
                "energy_telemetry": [{"t_s": [ts], "pairs": list(log["pair_names"]), "yielding": [0.0],
                                      "slack_J": [0.0], "position_margin_m": [0.0]} for ts in recorded_ticks(log)]}
    replay = plant_log(recorded, scn.controller, scn.sim)
    assert replay["indicator"].shape == log["indicator"].shape
    moving = np.linalg.norm(np.diff(log["obstacles"][:, 0], axis=0), axis=1) > 0
    assert moving.sum() > 1000                                  # the obstacle really moves
    assert np.max(np.abs(replay["indicator"] - log["indicator"])) <= 1e-4
    assert np.max(np.abs(replay["distance"] - log["distance"])) <= 1e-6
    # the yielding judge's approach speeds, every state's own (the replay's v after a reset, not the step's)
    assert np.max(np.abs(replay["robot_speed_before"][1:] - log["robot_speed_before"][1:])) <= 1e-9
    assert np.max(np.abs(replay["robot_speed"][1:] - log["robot_speed"][1:])) <= 1e-6
    assert np.max(np.abs(np.diff(log["robot_speed_before"][:, 0]))) > 1e-6      # a step's shift would show


def recorded_ticks(log):
    """The stamps of the ticks that led to each logged state (the state before)."""
    return np.concatenate([[0.0], log["t"][:-1]])


def test_a_state_after_a_held_or_braked_step_is_not_judged_as_the_ticks_result():
    """Real time: when the sim applies an older answer or the brake, the next state is not the
    result of the tick that answered the previous state, and is marked NOT_APPLIED instead of
    taking that tick's outcome (a 1 kHz run showed 2.5e-3 J 'on solved ticks' that were held steps)."""
    from energy_safety_controller.bag_io import NOT_APPLIED
    scn = load_scenario("nearby_constrained", 0.5)
    log = run(scn, progress=False)["log"]
    q0 = np.asarray(scn.sim["initial_positions_rad"], float)
    nj = len(q0)
    t = np.concatenate([[0.0], log["t"]])
    tau = np.vstack([np.zeros(nj), log["tau"]])
    answers = {round(ts * 1e9): c for ts, c in zip(t[:-1], log["tau_cmd"])}
    held = [50, 51, 200, 300]
    for i in held:                     # the step to state i applied the answer to state i − 2
        tau[i] = tau[i - 1]
    recorded = {"t": t, "names": list(scn.sim["joint_names"]), "q": np.vstack([q0, log["q"]]),
                "qd": np.vstack([np.zeros(nj), log["qd"]]), "tau": tau,
                "tau_cmd": np.vstack([log["tau_cmd"], np.full(nj, np.nan)]),
                "contact_force": log["contact_force"], "obstacles": [],
                "solver": [{"t_s": ts, "outcome": 0.0} for ts in t[:-1]], "answers": answers}
    out = plant_log(recorded, scn.controller, scn.sim)["outcome"]
    marked = np.flatnonzero(out == NOT_APPLIED) + 1          # the log starts after the first state
    assert sorted(marked) == held
    assert np.all(np.delete(out, np.array(held) - 1) == 0)


def test_commands_recorded_before_the_first_recorded_state_do_not_hide_the_rest():
    """A recorder that matched the command topic before /joint_states (a fresh-clone make test,
    the respawn test's bag: no τ_cmd paired at all): here 460 commands answer states the bag
    never saw, then the run. Each recorded state's
    command is found by its label (before, the 20-command window never got past the first ones:
    every τ_cmd NaN). An unlabelled stream is still paired by the window, and a state whose step
    applied something else (a held or braked step) gets none."""
    rng = np.random.default_rng(3)
    n_lost, n = 460, 300
    cmds = [rng.normal(0, 10, 7) for _ in range(n_lost + n)]
    labels = [k * 1_000_000 for k in range(n_lost + n)]          # command k answers state k (1 ms)
    state_ns = labels[n_lost:]
    efforts = [np.zeros(7)] + [np.clip(c, -5, 5) for c in cmds[n_lost:-1]]   # state k+1: clip(command k)
    efforts[150] = np.full(7, 0.123)           # step 149 applied something else (braked)
    tau = match_commands(state_ns, efforts, cmds, labels)
    ok = np.all(np.isfinite(tau), axis=1)
    assert ok[:-1].sum() == n - 2 and not ok[149] and not ok[-1]
    assert np.array_equal(tau[10], cmds[n_lost + 10])
    tau_unlabelled = match_commands(state_ns, efforts, cmds[n_lost:], [None] * n)
    assert np.array_equal(np.isfinite(tau_unlabelled), np.isfinite(tau))
