"""The control loop in the robot's process (control_loop.py): fast mode against the in-process run,
overruns on a virtual clock (deterministic: the injected stall is the only time that passes)."""
from types import SimpleNamespace

import numpy as np
import pybullet as pb
import pytest

from energy_safety_controller.control_loop import ControlLoop, SimulatedRobot
from energy_safety_controller.controller import SafetyController
from energy_safety_controller.bag_io import arm_log
from energy_safety_controller.experiments import limit_params, load_scenario
from energy_safety_controller.metrics import pair_energy, whole_arm_metrics
from energy_safety_controller.report import judge_plant_log
from energy_safety_controller.run_log import RunRecorder
from energy_safety_controller.safety import EnergyLimitParams, energy_limit
from energy_safety_controller.simulation import HumanSource, person_world, run, safety_probes
from energy_safety_controller.plant import make_plant

DURATION_S = 2.0


def _loop(scn, realtime=False, **kw):
    """A ControlLoop on the scenario's plant; its world feeds the obstacles as simulation.run does."""
    plant = make_plant(scn.sim, scn.controller)
    ctrl = SafetyController(scn.controller)
    sources, names = scn.sources(), scn.controller["obstacles.names"]

    def world(t):
        for name, src in zip(names, sources):
            smp = src.sample(t)
            if smp is not None:
                ctrl.set_obstacle(name, smp[1], smp[0])
            plant.move_obstacle(name, src.true_position(t))

    periods = []
    loop = ControlLoop(SimulatedRobot(plant, scn.controller["brake.gain_1_s"],
                                      scn.controller["limits.braking_acceleration_rad_s2"]), ctrl,
                       scn.sim["sim.max_hold_steps"], realtime=realtime, world=world,
                       on_period=periods.append, **kw)
    return loop, plant, periods


def test_fast_mode_equals_the_in_process_run():
    """A static obstacle (nearby_constrained): the same states as simulation.run to 1e-9 rad."""
    scn = load_scenario("nearby_constrained", DURATION_S)
    ref = run(scn, progress=False)["log"]
    loop, plant, periods = _loop(scn)
    loop.run(DURATION_S)
    end = plant.state()
    plant.close()
    q = np.array([p.q for p in periods[1:]] + [end.q])          # state after each step
    assert len(q) == len(ref["q"]) == round(DURATION_S / scn.controller["control_period_s"])
    assert np.max(np.abs(q - ref["q"])) <= 1e-9
    assert {p.kind for p in periods} == {"commanded"} and loop.stats.overruns == 0


class VirtualClock:
    """Time passes only by sleeping and by an injected stall."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.t += s


@pytest.mark.parametrize("stall_ms", [5.5, 0.4])
def test_an_overrun_holds_then_brakes_and_the_loop_skips_ahead(stall_ms):
    """A 5.5 ms stall inside one update at 1 kHz: that answer is late and dropped, the periods it
    covered are stepped with the held torque (max_hold_steps) then the brake, counted as one
    overrun with 5 missed cycles; the arm stays within its limits and back on task afterwards.
    A 0.4 ms stall fits in the period: no overrun."""
    scn = load_scenario("free_motion", DURATION_S)
    clock = VirtualClock()
    warnings = []
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=warnings.append)
    loop.stall = lambda k: clock.sleep(stall_ms * 1e-3) if k == 500 else None
    loop.run(DURATION_S)
    plant.close()
    s = loop.stats
    kinds = [p.kind for p in periods]
    if stall_ms < 1.0:
        assert s.overruns == 0 and set(kinds) == {"commanded"} and not warnings
        return
    hold = scn.sim["sim.max_hold_steps"]
    assert s.overruns == 1 and s.missed_periods == 5 and s.max_consecutive_misses == 5
    assert kinds[500:506] == ["held"] * (hold - 1) + ["braked"] * (6 - hold + 1)
    assert kinds[506:] == ["commanded"] * (len(kinds) - 506)
    assert len(warnings) == 1 and "Overrun detected!" in warnings[0] and "missed cycles: 5" in warnings[0]
    # sim time = the virtual wall time: the robot did not wait
    assert abs(periods[-1].t_s + plant.dt - clock.t) <= 1.5e-3
    robot = loop.controller.robot
    qd = np.array([p.qd for p in periods])
    assert np.max(np.abs(qd) / robot.velocity_limit) <= 1.0 + 1e-6
    tel = [p.telemetry for p in periods[-200:]]
    assert max(t.position_error_m for t in tel) < 0.01        # back on task


def test_a_held_command_never_carries_a_joint_past_its_limits():
    """Random overruns (seeded: 1.2–3.5 ms stalls on 10 % of the updates, virtual clock) over 12 s
    of free_motion, whose joints reach their velocity limits: a held period applies the last
    answer only while it keeps the joints within the one-step bounds the QP gave it, else the
    brake law. Judged in the plant (PyBullet's state after every step): no joint past its
    velocity or position limit. Before the check, holding took a joint to 1.03× its velocity limit."""
    duration = 12.0
    scn = load_scenario("free_motion", duration)
    clock = VirtualClock()
    stalls = _random_stalls(20151001, duration)
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)
    loop.stall = lambda k: clock.sleep(stalls.get(k, 0.0))
    loop.run(duration)
    end = plant.state()
    plant.close()
    robot = loop.controller.robot
    kinds = [p.kind for p in periods]
    assert kinds.count("held") > 500 and loop.stats.overruns > 1000
    qd = np.array([p.qd for p in periods[1:]] + [end.qd])       # the plant's state after each step
    q = np.array([p.q for p in periods[1:]] + [end.q])
    assert np.max(np.abs(qd) / robot.velocity_limit) <= 1.0 + 1e-6
    assert np.all(q >= robot.position_lower - 1e-9) and np.all(q <= robot.position_upper + 1e-9)


@pytest.mark.parametrize("seed", [1, pytest.param(3, marks=pytest.mark.slow)])   # seed 3: make test-all
def test_a_held_command_never_takes_a_pair_over_its_energy_limit(seed):
    """Random overruns (seeded: 1.2–3.5 ms stalls on 10 % of the updates, virtual clock) over 10 s
    of collision_constrained, whose obstacle comes at the arm, judged in the plant (a PyBullet
    replica of every state, report.judge_plant_log) on every step, held and braked ones too. A
    solved answer that rides its energy row (S_{k+1} = E_limit) gains another δt·gᵀq̈ of approach
    speed if held, while the distance closes: before the hold checked the energy rows, held steps
    went 1.2–2.0 mJ over E_limit."""
    duration = 10.0
    scn = load_scenario("collision_constrained", duration)
    clock = VirtualClock()
    stalls = _random_stalls(seed, duration)
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)
    recorder = RunRecorder(plant.joint_names)
    loop.on_period = recorder.add
    world, sources = loop.world, scn.sources()

    def recorded_world(t):
        world(t)
        for topic, src in zip(scn.controller["obstacles.topics"], sources):
            smp = src.sample(t)
            if smp is not None:
                recorder.add_obstacle(topic, smp[0], smp[1])

    loop.world = recorded_world
    loop.stall = lambda k: clock.sleep(stalls.get(k, 0.0))
    loop.run(duration)
    plant.close()
    run = recorder.run()
    kinds = list(run["kind"])
    assert kinds.count("held") > 200 and kinds.count("braked") > 500
    m = judge_plant_log("collision_constrained", run, duration)
    assert m["max_energy_excess_J"] <= 1e-4, m
    assert m["joint_velocity_violations"] == 0 and m["joint_position_violations"] == 0


def _random_stalls(seed, duration_s) -> dict:
    """Update index → stall [s]: 1.2–3.5 ms on 10 % of the updates, seeded."""
    rng = np.random.default_rng(seed)
    return {int(k): float(rng.uniform(1.2e-3, 3.5e-3))
            for k in rng.choice(int(duration_s * 1000), int(duration_s * 100), replace=False)}


def _reset(plant, state) -> None:
    for j, qj, vj in zip(plant.joints, state.q, state.qd):
        pb.resetJointState(plant.robot, j, qj, vj, physicsClientId=plant.client)


def _plant_excess(plant, scn, state) -> float:
    """max over pairs of S − E_limit(d) [J] at `state`, measured in the plant (PyBullet's state
    after resetting it there) against the obstacles' true motion at state.t_s."""
    c = scn.controller
    _reset(plant, state)
    lim = EnergyLimitParams(c["safety.E_safe_J"], c["safety.k_N"], c["safety.d_safe_m"], c["safety.d_max_m"])
    out = []
    for probe in safety_probes(plant, c):
        p, v, _, J, M = probe.measure(state.q, state.qd)
        for src, radius in zip(scn.sources(), c["obstacles.radii_m"]):
            centre, velocity = src.measured(state.t_s, plant.dt)
            d, _, _, S, _, _ = pair_energy(p, v, J, M, centre, radius, velocity)
            out.append(S - energy_limit(d, lim))
    return max(out)


def _step_from(plant, state, tau):
    _reset(plant, state)
    return plant.step(tau)


def test_an_answer_that_regains_its_energy_row_is_not_held_into_the_next_state():
    """collision_constrained at 8.9 s, the obstacle coming at the arm: two braked steps (an
    overrun) leave S under E_limit, and the next solved answer accelerates the arm back onto its
    energy row (S_{k+1} = E_limit). It meets its own state's rows; held into the next state, it
    fails them (SafetyController.meets_energy_rows; holds_into_next_state, which predicts that
    state on the model for controller_node's label, says so before). The plant agrees: applied
    there again, τ carries S over E_limit, where the brake law stays under. Far from the obstacle
    (0.5 s), an answer may be held."""
    scn = load_scenario("collision_constrained", 10.0)
    loop, plant, periods = _loop(scn)
    loop.run(0.5)
    ctrl, robot = loop.controller, loop.robot
    last = periods[-1]                # its answer, applied
    assert ctrl.holds_into_next_state(last.t_s, last.q, last.qd, last.tau)
    loop.run(8.4)
    for _ in range(2):
        loop.world(plant.t)
        plant.step(robot.brake(plant.state()))
    s0 = plant.state()
    loop.world(s0.t_s)
    tau, tel = ctrl.compute(s0.t_s, s0.q, s0.qd, s0.tau_applied)
    assert tel.solved and min(p.slack for p in tel.pairs) == 0.0
    assert ctrl.meets_energy_rows(s0.t_s, s0.q, s0.qd, tau)
    assert not ctrl.holds_into_next_state(s0.t_s, s0.q, s0.qd, tau)   # the label controller_node sends
    s1 = _step_from(plant, s0, tau)
    assert _plant_excess(plant, scn, s1) <= 1e-5                                # its own step: met
    assert not ctrl.meets_energy_rows(s1.t_s, s1.q, s1.qd, tau)
    assert _plant_excess(plant, scn, _step_from(plant, s1, tau)) > 1e-4        # held: over E_limit
    assert _plant_excess(plant, scn, _step_from(plant, s1, robot.brake(s1))) <= 0.0
    plant.close()


def test_the_hold_check_leaves_the_next_tick_as_it_was():
    """meets_energy_rows at every tick, at a state it did not come from (a perturbed one), of 2 s of
    nearby_constrained: the run's states equal the in-process run's to 1e-12 rad."""
    scn = load_scenario("nearby_constrained", DURATION_S)
    ref = run(scn, progress=False)["log"]
    loop, plant, periods = _loop(scn)
    ctrl = loop.controller
    compute = ctrl.compute
    rng = np.random.default_rng(7)

    def checked_compute(t, q, qd, tau_applied=None):
        if ctrl.config is not None:
            ctrl.meets_energy_rows(t, q + rng.normal(0, 0.01, 7), qd + rng.normal(0, 0.1, 7), rng.normal(0, 5, 7))
        return compute(t, q, qd, tau_applied)

    ctrl.compute = checked_compute
    loop.run(DURATION_S)
    end = plant.state()
    plant.close()
    q = np.array([p.q for p in periods[1:]] + [end.q])
    assert np.max(np.abs(q - ref["q"])) <= 1e-12


def test_a_held_command_keeps_the_arms_share_under_every_limit_with_a_person():
    """human_reaches_in, whole arm, 5 s (the walk up and the reach in), random overruns as above:
    every step judged in a replica with the person (bag_io.arm_log), the held and braked ones by
    the arm's share of S (the person's own approach is not the arm's to undo; S itself is over
    E_limit on them by up to 9 J, the person pushing in). This held before the hold checked the
    energy rows too (the pairs near the person mostly ride floors, not E_limit(d)); it is here so
    that the whole arm's held and braked steps stay judged."""
    duration = 5.0
    scn = load_scenario("human_reaches_in", duration)
    human = HumanSource(scn.human)
    plant = make_plant(scn.sim, scn.controller, human.true_keypoints(0.0))
    ctrl = SafetyController(scn.controller)
    recorder = RunRecorder(plant.joint_names, list(plant.bodies()),
                           [plant.link_names[i] for i in sorted(plant.link_names)])
    topic = scn.controller["human.topic"]
    world = person_world(plant, ctrl, scn.sim, human, lambda stamp, kp: recorder.add_keypoints(topic, stamp, kp))

    clock = VirtualClock()
    stalls = _random_stalls(11, duration)
    loop = ControlLoop(SimulatedRobot(plant, scn.controller["brake.gain_1_s"],
                                      scn.controller["limits.braking_acceleration_rad_s2"], link_contacts=True),
                       ctrl, scn.sim["sim.max_hold_steps"], realtime=True, clock=clock, sleep=clock.sleep,
                       world=world, on_period=recorder.add, warn=lambda s: None)
    loop.stall = lambda k: clock.sleep(stalls.get(k, 0.0))
    loop.run(duration)
    plant.close()
    run_ = recorder.run()
    log = arm_log(run_, scn.controller, scn.sim, until_s=duration)
    m = whole_arm_metrics(log, limit_params(scn.controller))
    near = np.any(np.isfinite(log["distance"]) & (log["distance"] <= scn.controller["safety.d_max_m"]), axis=1)
    held = np.asarray(log["outcome"]) == 3
    assert (near & held).sum() > 200
    assert m["max_robot_share_excess_not_applied_J"] <= 1e-4
    assert m["max_energy_excess_solved_J"] <= 1e-4


def test_the_hold_check_after_an_overrun_uses_the_late_ticks_own_rows():
    """After an overrun, the first missed period holds the last answer only if it meets the energy
    rows of the state the late tick answered (ControlLoop._holds). The late tick has just built
    those rows: the check takes them instead of building them again (for the whole arm near a
    person, as long as a tick's rows, at the moment the loop is already late, and in the same
    thread as the robot's catch-up steps), and finds what rows built anew find, to the bit.
    human_reaches_in, 6 s, random overruns on a virtual clock."""
    duration = 6.0
    scn = load_scenario("human_reaches_in", duration)
    human = HumanSource(scn.human)
    plant = make_plant(scn.sim, scn.controller, human.true_keypoints(0.0))
    ctrl = SafetyController(scn.controller)
    world = person_world(plant, ctrl, scn.sim, human)
    builds, checks = [0], []
    build, check = ctrl._energy_rows, ctrl.meets_energy_rows

    def counted_build(*a):
        builds[0] += 1
        return build(*a)

    def spied_check(t, q, qd, tau):
        before = builds[0]
        met = check(t, q, qd, tau)
        if builds[0] == before:   # reused; the same check on rows built anew
            reused = ctrl.held_energy_excess_J(t, q, qd, tau)
            kept, ctrl._tick_rows = ctrl._tick_rows, None
            fresh, met_fresh = ctrl.held_energy_excess_J(t, q, qd, tau), check(t, q, qd, tau)
            ctrl._tick_rows = kept
            checks.append((reused, fresh, met, met_fresh))
        else:
            checks.append(None)
        return met

    ctrl._energy_rows, ctrl.meets_energy_rows = counted_build, spied_check
    clock = VirtualClock()
    stalls = _random_stalls(11, duration)
    loop = ControlLoop(SimulatedRobot(plant, scn.controller["brake.gain_1_s"],
                                      scn.controller["limits.braking_acceleration_rad_s2"], link_contacts=True),
                       ctrl, scn.sim["sim.max_hold_steps"], realtime=True, clock=clock, sleep=clock.sleep,
                       world=world, warn=lambda s: None)
    loop.stall = lambda k: clock.sleep(stalls.get(k, 0.0))
    loop.run(duration)
    plant.close()
    assert len(checks) > 300 and loop.stats.held > 100
    assert all(c is not None for c in checks), f"{sum(c is None for c in checks)} of {len(checks)} checks rebuilt the rows"
    for reused_excess, fresh_excess, met, met_fresh in checks:
        assert reused_excess == fresh_excess and met == met_fresh
    excess = np.array([c[0] for c in checks])
    near = np.isfinite(excess)          # -inf: no active row (the person beyond d_max)
    assert near.sum() > 100 and np.ptp(excess[near]) > 0.0
    assert any(c[2] for c in checks)


def test_a_non_finite_torque_never_meets_the_energy_rows():
    """A NaN in the held torque gives a NaN excess; it must refuse the hold (the brake), not pass."""
    scn = load_scenario("nearby_constrained", 0.1)
    ctrl = SafetyController(scn.controller)
    q = np.asarray(scn.sim["initial_positions_rad"], float)
    ctrl.compute(0.0, q, np.zeros(7))
    assert ctrl.meets_energy_rows(0.001, q, np.zeros(7), ctrl.last_result.tau)
    tau = ctrl.last_result.tau.copy()
    tau[2] = np.nan
    assert not ctrl.meets_energy_rows(0.001, q, np.zeros(7), tau)
    assert not ctrl.meets_energy_rows(0.0, q, np.zeros(7), tau)   # the tick's own state


def test_the_hold_check_refuses_a_torque_that_leaves_the_velocity_box_and_keeps_the_brake():
    scn = load_scenario("free_motion", 0.1)
    plant = make_plant(scn.sim, scn.controller)
    robot = SimulatedRobot(plant, 10.0, scn.controller["limits.braking_acceleration_rad_s2"])
    q = np.array([0.3, 0.5, -0.2, -1.0, 0.4, 0.6, 0.1])
    qd = np.zeros(7)
    qd[5] = plant.velocity_limit[5] * (1.0 - 1e-4)          # just under joint 6's velocity limit
    state = SimpleNamespace(q=q, qd=qd)                       # keeps_limits reads q, q̇ and the plant's model
    b = plant.inverse_dynamics(q, qd, np.zeros(7))
    push = b.copy()
    push[5] += 0.5 * plant.torque_limit[5]                    # accelerates joint 6 on, past its limit
    assert not robot.keeps_limits(state, push)
    assert robot.keeps_limits(state, robot.brake(state))     # the brake law decelerates: kept
    assert robot.keeps_limits(state, b - 0.1 * (plant.mass_matrix(q) @ qd))
    plant.close()


def test_a_negative_hold_is_refused():
    scn = load_scenario("free_motion", 0.1)
    plant = make_plant(scn.sim, scn.controller)
    with pytest.raises(ValueError, match="max_hold_steps"):
        ControlLoop(SimulatedRobot(plant, 10.0, np.full(7, 10.0)), SafetyController(scn.controller), -1)
    plant.close()


class SlowRobot:
    """A robot interface whose every step costs virtual time (a simulated robot stepped by the
    loop itself, as SimulatedRobot's PyBullet step is): `step_s` per write, `check_s` per brake law
    and per hold check (SimulatedRobot's run on the plant's model)."""

    def __init__(self, robot, clock, step_s, check_s=0.0):
        self.robot, self.clock, self.step_s, self.check_s = robot, clock, step_s, check_s
        self.period_s = robot.period_s

    def read(self):
        return self.robot.read()

    def write(self, tau):
        self.clock.sleep(self.step_s)
        return self.robot.write(tau)

    def brake(self, state):
        self.clock.sleep(self.check_s)
        return self.robot.brake(state)

    def keeps_limits(self, state, tau):
        self.clock.sleep(self.check_s)
        return self.robot.keeps_limits(state, tau)


def test_after_an_overrun_the_loop_is_back_on_time_even_when_the_robots_steps_cost_time():
    """Every update takes 0.6 ms and every step of the simulated robot 0.35 ms (0.95 ms of 1 ms):
    one 1.5 ms stall, and the periods it covered are stepped by the loop, each costing time, so
    the next period starts late. The lateness is not carried on: one overrun, the loop answers
    every period again within five of the stall, and robot time stays the (virtual) wall time."""
    scn = load_scenario("free_motion", 1.0)
    clock = VirtualClock()
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)
    loop.robot = SlowRobot(loop.robot, clock, 0.35e-3)
    loop.stall = lambda k: clock.sleep(0.6e-3 + (1.5e-3 if k == 300 else 0.0))
    loop.run(1.0)
    plant.close()
    kinds = [p.kind for p in periods]
    assert kinds[:300] == ["commanded"] * 300 and kinds[300] != "commanded"
    assert kinds[305:] == ["commanded"] * (len(kinds) - 305), kinds[300:330]
    # the three periods the late update covered took 1.05 ms to step: the next began 0.15 ms
    # before they ended, time enough for an update (0.6 ms), which answered it, not stepped too
    assert loop.stats.overruns == 1 and loop.stats.missed_periods == 2
    assert abs(periods[-1].t_s + plant.dt - clock.t) <= 1.5e-3      # robot time = the virtual wall time


def test_a_catch_up_that_outlasts_its_periods_is_not_carried_into_the_next_update():
    """Every update takes 0.6 ms and a step 0.1 ms, but a step the loop owes after an overrun costs
    0.7 ms (the hold check or the brake law first, then the step): one 1.2 ms stall, and the two
    periods it covered take 1.4 ms to step, past the next period's start. Those periods passed
    without an answer too: they are stepped as well, until the loop is ahead of a deadline, so the
    next update starts on time (ros2_control: the next period that has not begun). Carried into
    the next update instead, each late start made the next overrun, for the rest of the run."""
    scn = load_scenario("free_motion", 1.0)
    clock = VirtualClock()
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)
    loop.robot = SlowRobot(loop.robot, clock, 0.1e-3, check_s=0.6e-3)
    loop.stall = lambda k: clock.sleep(0.6e-3 + (1.2e-3 if k == 300 else 0.0))
    loop.run(1.0)
    plant.close()
    kinds = [p.kind for p in periods]
    assert kinds[:300] == ["commanded"] * 300 and kinds[300] != "commanded"
    assert "commanded" in kinds[300:], f"no period answered after the stall: {loop.stats.overruns} overruns"
    first = 300 + kinds[300:].index("commanded")
    assert first <= 315 and kinds[first:] == ["commanded"] * (len(kinds) - first), kinds[300:340]
    s = loop.stats
    assert s.overruns == 1 and s.missed_periods == first - 301 and s.max_consecutive_misses == first - 301
    assert abs(periods[-1].t_s + plant.dt - clock.t) <= 1.5e-3      # robot time = the virtual wall time


def test_updates_that_never_fit_their_period_brake_the_robot_in_step_with_the_clock():
    """Every update takes 1.5 ms at 1 kHz, so none answers its period: held, then braked. The
    catch-up never steps a period before it has begun (robot time never ahead of the wall
    clock), however slow the updates it expects, and the run ends."""
    scn = load_scenario("free_motion", 0.3)
    clock = VirtualClock()
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)

    start = []    # (robot time, wall time) at the first answer: the robot's clock starts there

    def on_period(p):
        if not start:
            start.append((p.t_s, clock.t))
        ahead = (p.t_s - start[0][0]) - (clock.t - start[0][1])
        assert ahead <= 1e-9, f"the period at {p.t_s:.4f} s was stepped {ahead * 1e3:.2f} ms before it began"
        periods.append(p)
    loop.on_period = on_period
    loop.stall = lambda k: clock.sleep(1.5e-3)
    loop.run(0.3)
    plant.close()
    kinds = [p.kind for p in periods]
    assert kinds[0] == "commanded" and "commanded" not in kinds[1:] and loop.stats.braked > 200
    assert abs(periods[-1].t_s + plant.dt - clock.t) <= 2.5e-3      # robot time = the virtual wall time


def test_inputs_are_taken_in_the_idle_time_not_in_the_periods_budget():
    """Every update takes 0.8 ms; every 10th period's inputs (a keypoint frame: tracks and the
    person's bodies) 0.3 ms. Taken inside the period, 0.8 + 0.3 ms overruns it; taken after the
    write, in the idle time before the next deadline, they fit: no overrun. The world still runs
    once per period, for that period's time, before its update."""
    scn = load_scenario("free_motion", 0.5)
    clock = VirtualClock()
    loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None)
    world, seen, computed = loop.world, [], []

    def slow_world(t):
        seen.append(t)
        world(t)
        if len(seen) % 10 == 0:
            clock.sleep(0.3e-3)

    compute = loop.controller.compute

    def recorded_compute(t, *a):
        computed.append(t)
        return compute(t, *a)

    loop.world, loop.controller.compute = slow_world, recorded_compute
    loop.stall = lambda k: clock.sleep(0.8e-3)
    loop.run(0.5)
    plant.close()
    assert loop.stats.overruns == 0, [p.kind for p in periods][:30]
    assert [p.kind for p in periods] == ["commanded"] * len(periods)
    assert seen[:len(computed)] == computed and len(seen) <= len(computed) + 1


class PolledClock(VirtualClock):
    """Each read of the clock takes `read_s`: polling it is what lets time pass while spinning."""

    def __init__(self, read_s):
        super().__init__()
        self.read_s, self.sleeps = read_s, []

    def __call__(self):
        self.t += self.read_s
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += s

    def stall(self, s):
        self.t += s


def test_the_wake_spin_sleeps_short_of_each_deadline_then_polls_to_it():
    """wake_spin_s = 0.4 ms at 1 kHz, updates of 0.3 ms (0.75 ms every 50th period): each period
    sleeps to 0.4 ms before its deadline, or, with less time left, still sleeps a tenth of the
    period before polling (a SCHED_FIFO loop that never sleeps is throttled); every period starts
    at its deadline (never before it, late only by one clock read), and the arm moves as with
    plain sleeps."""
    scn = load_scenario("free_motion", 0.3)
    runs = {}
    for spin in (0.0, 4e-4):
        clock = PolledClock(1e-6)
        loop, plant, periods = _loop(scn, realtime=True, clock=clock, sleep=clock.sleep, warn=lambda s: None,
                                     wake_spin_s=spin)
        loop.stall = lambda k: clock.stall(0.75e-3 if k % 50 == 0 else 0.3e-3)
        loop.run(0.3)
        plant.close()
        late = np.array(loop.stats.lateness_s)
        assert loop.stats.overruns == 0 and {p.kind for p in periods} == {"commanded"}
        assert np.all(late >= 0.0) and np.all(late <= 2e-6)
        sleeps = np.array(clock.sleeps)
        runs[spin] = np.array([p.q for p in periods])
        if spin:
            assert len(sleeps) == len(periods) - 1                   # one sleep a period (the first: at start)
            assert np.all(sleeps <= 1e-3 - spin + 1e-9)               # woken 0.4 ms early at least, then polling
            assert np.all(sleeps >= 0.1e-3 - 1e-9)                    # ... and never without a sleep
            assert np.median(sleeps) <= 1e-3 - 0.3e-3 - spin + 1e-9
            assert np.sum(sleeps < 0.2e-3) == np.sum([k % 50 == 0 for k in range(1, len(periods))])
    assert np.array_equal(runs[0.0], runs[4e-4])


def test_a_negative_wake_spin_is_refused():
    scn = load_scenario("free_motion", 0.1)
    with pytest.raises(ValueError, match="wake_spin_s must be >= 0"):
        _loop(scn, realtime=True, wake_spin_s=-1e-4)
