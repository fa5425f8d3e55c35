"""The ROS 2 system over real DDS, nodes in separate processes, one isolated domain per test run."""
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PointStamped, PoseArray
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.ros.ros_common import LATCHED, stamp_to_s
from energy_safety_controller.safety import EnergyLimitParams, energy_limit
from energy_safety_controller.simulation import run

from ros_helpers import CONFIG, Listener, isolated_domain, max_q_difference, node_process, spin_until, stop

DEFAULTS = CONFIG / "defaults.yaml"


_DOMAINS = iter(range(1000))


@pytest.fixture
def ros():
    yield from isolated_domain(0, _DOMAINS)


def _files(scenario):
    return [DEFAULTS, CONFIG / f"{scenario}.yaml"]


def _system(scenario, tmp_path, sim_params=(), ctrl_params=()):
    files = _files(scenario)
    sim = node_process("sim_node", files, sim_params, tmp_path)
    ctrl = node_process("controller_node", files, ["use_sim_time:=true", *ctrl_params], tmp_path)
    return sim, ctrl


def clock_rate(msgs) -> tuple[int, float]:
    """(the distinct /clock stamps, how many per second of sim time)."""
    t = sorted({stamp_to_s(m.clock) for m in msgs})
    return len(t), (len(t) - 1) / (t[-1] - t[0])


def test_lockstep_ros_run_equals_the_in_process_run(ros, tmp_path):
    """Every state of a lockstep run over DDS equals the in-process run's (1e-9 rad); /clock goes
    out at sim.clock_rate_hz of sim time, not with every state (each wakes every use_sim_time node)."""
    from rosgraph_msgs.msg import Clock
    duration = 2.2
    listener = Listener({"/joint_states": JointState, "/clock": Clock})
    files = _files("nearby_constrained")
    sim = node_process("sim_node", files, (), tmp_path)
    ctrl = None
    try:
        # the sim re-announces state 0 until the first command: once we hear it, we are matched
        # and will see every step; only then start the controller
        assert spin_until(listener, lambda: len(listener.msgs["/joint_states"]) > 0, 60.0)
        ctrl = node_process("controller_node", files, ["use_sim_time:=true"], tmp_path)
        ok = spin_until(listener, lambda: len(listener.msgs["/joint_states"]) > 0 and
                        listener.msgs["/joint_states"][-1].header.stamp.sec >= duration, 180.0)
        assert ok, "lockstep run did not reach 2.2 s of sim time"
    finally:
        stop(*[p for p in (ctrl, sim) if p is not None])
        listener.destroy_node()
    ros_q = {}
    for m in listener.msgs["/joint_states"]:
        ros_q[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = np.array(m.position)
    scn = load_scenario("nearby_constrained", duration)
    log = run(scn, progress=False)["log"]
    worst, compared = max_q_difference(ros_q, log)
    assert compared >= 2000, compared
    assert worst <= 1e-9, f"max |q_ros − q_in_process| = {worst:.3e} rad"
    assert np.max(np.abs(log["q"][-1] - log["q"][0])) > 0.1  # the arm really moved
    n, rate = clock_rate(listener.msgs["/clock"])
    assert n > 100 and rate <= 1.05 * scn.sim["sim.clock_rate_hz"], (n, rate)


def _param(name, value):
    v = ParameterValue()
    if isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    return ParameterMsg(name=name, value=v)


def _call(node, client, request, timeout=20.0):
    assert client.wait_for_service(timeout_sec=timeout), client.srv_name
    fut = client.call_async(request)
    assert spin_until(node, fut.done, timeout)
    return fut.result()


def _energy_limit(msg):
    fields = msg.layout.dim[1].label.split(",")
    return msg.data[fields.index("energy_limit_J")]


def _field(msg, name):
    return msg.data[msg.layout.dim[1].label.split(",").index(name)]


def test_parameters_through_rcl_interfaces_services(ros, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    node = Listener({"/controller_node/energy": Float64MultiArray})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append(m) if m.status[0].name.endswith("controller") else None, 10)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 50, 60.0)
        # stop_before_obstacle: E_safe = 0 J, k = 0.44 N, d_safe = 0.2 m, d_max = 1.5 m
        lim = EnergyLimitParams(0.0, 0.44, 0.2, 1.5)
        assert _energy_limit(energy[-1]) == pytest.approx(energy_limit(_field(energy[-1], "distance_m"), lim), abs=1e-12)
        set_srv = node.create_client(SetParameters, "/controller_node/set_parameters")
        atomic = node.create_client(SetParametersAtomically, "/controller_node/set_parameters_atomically")
        get_srv = node.create_client(GetParameters, "/controller_node/get_parameters")
        # valid: a large d_safe puts the arm in the safe zone, where E_limit = E_safe
        r = _call(node, atomic, SetParametersAtomically.Request(parameters=[
            _param("safety.d_safe_m", 1.0), _param("safety.d_max_m", 2.0), _param("safety.E_safe_J", 0.05)]))
        assert r.result.successful, r.result.reason
        n0 = len(energy)
        assert spin_until(node, lambda: len(energy) > n0 + 20, 30.0)
        assert _energy_limit(energy[-1]) == pytest.approx(0.05)
        # invalid: out of range, and a cross-field rule against the current values
        r = _call(node, set_srv, SetParameters.Request(parameters=[_param("safety.E_safe_J", -1.0)]))
        assert not r.results[0].successful
        r = _call(node, set_srv, SetParameters.Request(parameters=[_param("safety.d_safe_m", 3.0)]))
        assert not r.results[0].successful and "safety.d_max_m" in r.results[0].reason
        # switching the constraint off live is refused (safety.allow_runtime_disable is false)
        r = _call(node, set_srv, SetParameters.Request(parameters=[_param("safety.enabled", False)]))
        assert not r.results[0].successful and "allow_runtime_disable" in r.results[0].reason
        # loosened beyond the start-up values: /diagnostics says so
        assert spin_until(node, lambda: any("loosened" in d.status[0].message and
                                            d.status[0].level == DiagnosticStatus.WARN for d in diags), 5.0)
        # read-only
        r = _call(node, set_srv, SetParameters.Request(parameters=[_param("control_period_s", 0.002)]))
        assert not r.results[0].successful and "read-only" in r.results[0].reason.lower()
        g = _call(node, get_srv, GetParameters.Request(names=["safety.d_safe_m", "safety.E_safe_J", "control_period_s"]))
        assert [v.double_value for v in g.values] == [1.0, 0.05, 0.001]  # the running config stayed
        n0 = len(energy)
        assert spin_until(node, lambda: len(energy) > n0 + 20, 30.0)
        assert _energy_limit(energy[-1]) == pytest.approx(0.05)
    finally:
        stop(ctrl, sim)
        node.destroy_node()


def test_obstacle_from_another_process_moves_the_sim_body_and_the_controller_reacts(ros, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from visualization_msgs.msg import MarkerArray
    from rosgraph_msgs.msg import Clock
    node = Listener({"/controller_node/energy": Float64MultiArray, "/sim_node/obstacles": PoseArray,
                     "/clock": Clock})
    diags, markers = [], []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    node.create_subscription(MarkerArray, "/controller_node/markers", markers.append, 10)
    pub = node.create_publisher(PointStamped, "/obstacle", LATCHED)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        energy, bodies = node.msgs["/controller_node/energy"], node.msgs["/sim_node/obstacles"]
        assert spin_until(node, lambda: len(energy) > 20 and bodies and node.msgs["/clock"], 60.0)
        d0 = energy[-1].data[0]
        target = (0.5, 0.0, 1.5)   # 1.2 m above its configured place
        msg = PointStamped()
        msg.header.frame_id = "lwr_base_link"
        msg.point.x, msg.point.y, msg.point.z = target

        def moved():
            msg.header.stamp = node.msgs["/clock"][-1].clock   # on the system's (sim) clock
            pub.publish(msg)
            p = bodies[-1].poses[0].position if bodies else None
            return p is not None and abs(p.z - 1.5) < 1e-9
        assert spin_until(node, moved, 30.0), "sim body did not follow the obstacle topic"
        n0 = len(energy)
        assert spin_until(node, lambda: len(energy) > n0 + 20, 30.0)
        d1 = energy[-1].data[0]
        assert d1 > d0 + 0.5   # the controller now measures the new, farther obstacle
        bad = PointStamped()
        bad.header.frame_id = "camera_link"
        bad.point.z = 0.3
        pub.publish(bad)  # wrong frame: rejected by both
        n1 = len(energy)
        spin_until(node, lambda: len(energy) > n1 + 50, 5.0)
        assert abs(bodies[-1].poses[0].position.z - 1.5) < 1e-9            # the sim rejected it
        assert abs(energy[-1].data[0] - d1) < 0.05                          # so did the controller
        # diagnostics at >= 1 Hz, and markers: the obstacle sphere and its d_safe / d_max shells.
        # Judged on a report stamped after all of the above: the ones sent before the controller's
        # first tick (a slow start) say "waiting for joint_states", truly
        t_end = stamp_to_s(node.msgs["/clock"][-1].clock)
        is_ctrl = lambda d: d.status[0].name.endswith("controller")  # noqa: E731 - the sim reports too
        fresh = lambda: [d.status[0] for d in diags if is_ctrl(d) and stamp_to_s(d.header.stamp) >= t_end]  # noqa: E731
        assert spin_until(node, lambda: sum(map(is_ctrl, diags)) >= 2 and fresh() and markers, 10.0)
        ctrl_diags = fresh()
        assert ctrl_diags[-1].level == DiagnosticStatus.OK, ctrl_diags[-1].message   # static, seen, solved
        assert "energy constraint met" in ctrl_diags[-1].message
        ns = {m.ns for m in markers[-1].markers}
        assert ns == {"obstacle/obstacle", "obstacle/d_safe", "obstacle/d_max"}
        assert abs(markers[-1].markers[0].pose.position.z - 1.5) < 1e-9
    finally:
        stop(ctrl, sim)
        node.destroy_node()


@pytest.mark.wall_clock
def test_watchdog_brakes_the_arm_to_rest_when_the_controller_dies(ros, tmp_path):
    """SIGKILL the controller while the arm moves fast: the sim brakes under its watchdog, keeps
    stepping on its own (sim time runs on: 2 s of it after the kill), and the arm is at rest.
    Judged on sim time, not on a wall-clock window: a loaded machine steps the braking sim
    slower than real time (a CPU hog's CI run saw 0.1 s of sim time in 4 s of wall)."""
    node = Listener({"/joint_states": JointState, "/sim_node/status": String})
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.command_timeout_s:=0.2"])
    stamp = (lambda m: m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
    try:
        js = node.msgs["/joint_states"]
        # until the arm moves fast (leg 0, mid-way)
        assert spin_until(node, lambda: js and np.max(np.abs(js[-1].velocity)) > 0.3, 120.0)
        ctrl.kill()
        ctrl.wait()
        t_kill = stamp(js[-1])
        assert spin_until(node, lambda: any("braking" in m.data for m in node.msgs["/sim_node/status"]), 10.0)
        assert spin_until(node, lambda: stamp(js[-1]) >= t_kill + 2.0, 60.0), stamp(js[-1])   # sim time runs on
        last = js[-1]
        assert np.max(np.abs(last.velocity)) < 1e-2, last.velocity  # at rest, not fallen
    finally:
        stop(ctrl, sim)
        node.destroy_node()


VELOCITY_LIMIT = np.array([1.9199, 1.9199, 2.2340, 2.2340, 3.5605, 3.2114, 3.2114])  # URDF [rad/s]


def _sim_diag(diags):
    out = [d.status[0] for d in diags if d.status and d.status[0].name.endswith(": sim")]
    return out[-1] if out else None


@pytest.mark.wall_clock
@pytest.mark.parametrize("allowed", [0, 1])
def test_the_realtime_sim_holds_a_command_no_longer_than_its_label_allows(ros, tmp_path, allowed):
    """Real time at 10 ms: a controller of the test's answers every other state with gravity
    compensation (which keeps the joints within their bounds), labelled "holdable steps=N" as
    controller_node labels its commands (command.hold_check). The unanswered states are held
    where N = 1 and braked where N = 0: never held (the sim's /diagnostics counts)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import MultiArrayDimension
    from energy_safety_controller.dynamics import RobotModel
    from energy_safety_controller.configs import default_urdf
    from energy_safety_controller.params import LWR_JOINTS, answer_label, hold_label
    model = RobotModel(default_urdf(), LWR_JOINTS)
    node = Listener({})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    pub = node.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
    seen = [0]

    def answer(msg):
        seen[0] += 1
        if seen[0] % 2:
            return
        _, b = model.state_terms(np.array(msg.position), np.array(msg.velocity))
        cmd = Float64MultiArray()
        cmd.layout.dim = [MultiArrayDimension(label=answer_label(msg.header.stamp), size=7, stride=7),
                          MultiArrayDimension(label=hold_label(allowed), size=1, stride=1)]
        cmd.data = b.tolist()
        pub.publish(cmd)

    node.create_subscription(JointState, "/joint_states", answer, 10)
    sim = node_process("sim_node", _files("free_motion"),
                       ["sim.mode:=realtime", "control_period_s:=0.01", "sim.max_hold_steps:=3"], tmp_path)
    try:
        assert spin_until(node, lambda: seen[0] > 400, 60.0)
        assert spin_until(node, lambda: _sim_diag(diags) is not None, 5.0)
        c = {kv.key: int(kv.value) for kv in _sim_diag(diags).values}
        print(f"holdable steps={allowed}: {c}")
        assert c["steps_commanded"] > 100
        if allowed:
            assert c["steps_held"] > 50
        else:
            assert c["steps_held"] == 0 and c["steps_braked"] > 50
    finally:
        stop(sim)
        node.destroy_node()


@pytest.mark.wall_clock
@pytest.mark.parametrize("period,hog", [pytest.param(0.004, False, marks=pytest.mark.slow),   # make test-all
                                        (0.004, True), (0.001, True)])
def test_realtime_never_runs_away_late_commands_end_in_the_brake(ros, tmp_path, period, hog):
    """Real time, with and without a CPU hog on one core: a command is used at most
    sim.max_hold_steps steps after the state it answers, then the brake; the arm stays within
    1.2× its velocity limits. (At 1 ms a Python round trip is later than that: it brakes.)"""
    import subprocess
    import sys
    from diagnostic_msgs.msg import DiagnosticArray
    node = Listener({"/joint_states": JointState, "/controller_node/solver": Float64MultiArray})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
    per = [f"control_period_s:={period}"]
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.mode:=realtime", *per], ctrl_params=per)
    try:
        js = node.msgs["/joint_states"]
        assert spin_until(node, lambda: len(js) > 10, 60.0)
        # the window starts once the controller answers (its start-up under load took > 5 s once)
        assert spin_until(node, lambda: len(node.msgs["/controller_node/solver"]) > 0, 60.0)
        spin_until(node, lambda: False, 5.0)
        qd = np.array([m.velocity for m in js])
        assert np.all(np.isfinite(qd)) and np.all(np.isfinite([m.position for m in js]))
        assert np.max(np.abs(qd) / VELOCITY_LIMIT) <= 1.2
        assert spin_until(node, lambda: _sim_diag(diags) is not None, 5.0)
        c = {kv.key: int(kv.value) for kv in _sim_diag(diags).values}
        print(f"real time {period * 1e3:.0f} ms, hog={hog}: {c}")
        assert c["steps"] == c["steps_commanded"] + c["steps_held"] + c["steps_braked"] > 500
        if period == 0.004 and not hog:
            assert c["steps_commanded"] + c["steps_held"] > 0          # the controller drives it
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
        stop(ctrl, sim)
        node.destroy_node()


@pytest.mark.wall_clock
def test_at_1_khz_the_controller_answers_the_newest_state_not_a_backlog(ros, tmp_path):
    """Real time at 1 ms: a controller slower than the sim must answer the newest state, never
    work through a queue of old ones (each answer then seconds late, every step braked). /clock
    goes out at sim.clock_rate_hz, not with each step (every use_sim_time node wakes for each)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    node = Listener({"/controller_node/solver": Float64MultiArray, "/clock": Clock})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    per = ["control_period_s:=0.001"]
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.mode:=realtime", *per], ctrl_params=per)
    try:
        assert spin_until(node, lambda: len(node.msgs["/controller_node/solver"]) > 0, 60.0)
        spin_until(node, lambda: False, 8.0)
        n0 = len(diags)
        assert spin_until(node, lambda: len(diags) > n0 and _sim_diag(diags[n0:]) is not None, 5.0)
        values = {kv.key: kv.value for kv in _sim_diag(diags[n0:]).values}
        print(values)
        assert int(values["command_latency_samples"]) > 100
        assert float(values["command_latency_p99_us"]) <= 1e5, values   # ≤ 0.1 s
        n, rate = clock_rate(node.msgs["/clock"])
        rate_hz = load_scenario("free_motion").sim["sim.clock_rate_hz"]
        print(f"/clock: {n} messages, {rate:.0f} per sim second (sim.clock_rate_hz {rate_hz})")
        assert 0.5 * rate_hz <= rate <= 1.2 * rate_hz
    finally:
        stop(ctrl, sim)
        node.destroy_node()


@pytest.mark.wall_clock
def test_a_second_command_publisher_cannot_step_the_arm(ros, tmp_path):
    """Lockstep: a rogue publisher of (unlabelled) zero torques beside the controller: its
    commands are refused and never applied, /diagnostics says why, the controller drives on."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    node = Listener({"/joint_states": JointState, "/sim_node/status": String})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.command_timeout_s:=0.2"])
    try:
        js = node.msgs["/joint_states"]
        assert spin_until(node, lambda: len(js) > 500, 60.0)
        rogue = node.create_publisher(Float64MultiArray, "/effort_controller/commands", 10)
        zero = Float64MultiArray(data=[0.0] * 7)
        status = node.msgs["/sim_node/status"]
        assert spin_until(node, lambda: (rogue.publish(zero) or
                                         any("publishers on effort_controller/commands" in m.data for m in status)), 10.0)
        n0 = len(js)
        # the controller drives on while the rogue publishes: 200 more states, at lockstep's pace on this
        # machine (it took 194 in 2 s under a CPU hog); a loop the rogue stalled never gets there
        assert spin_until(node, lambda: rogue.publish(zero) or len(js) > n0 + 200, 30.0), len(js) - n0
        assert not any(np.all(np.array(m.effort) == 0.0) for m in js[n0:])   # no zero torque applied
        d = _sim_diag(diags)
        assert d.level == DiagnosticStatus.ERROR and "publishers" in d.message
        assert {kv.key: int(kv.value) for kv in d.values}["commands_refused"] > 0
        node.destroy_publisher(rogue)
        assert spin_until(node, lambda: any("one command publisher again" in m.data for m in status), 30.0)
    finally:
        stop(ctrl, sim)
        node.destroy_node()


@pytest.mark.wall_clock
def test_the_sim_survives_commands_resuming_after_a_watchdog_brake(ros, tmp_path):
    """SIGSTOP the controller past the command timeout, then SIGCONT: the sim brakes, then resumes."""
    import signal
    node = Listener({"/joint_states": JointState, "/sim_node/status": String})
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.command_timeout_s:=0.2"])
    try:
        status = node.msgs["/sim_node/status"]
        js = node.msgs["/joint_states"]
        assert spin_until(node, lambda: len(js) > 200, 60.0)
        ctrl.send_signal(signal.SIGSTOP)
        assert spin_until(node, lambda: any("braking" in m.data for m in status), 10.0)
        spin_until(node, lambda: False, 1.0)
        ctrl.send_signal(signal.SIGCONT)
        released = spin_until(node, lambda: any("brake released" in m.data for m in status), 20.0)
        # what the sim said instead, and whether the controller still lives
        assert released, ([m.data for m in status][-8:], "controller exit code", ctrl.poll())
        n0 = len(js)
        assert spin_until(node, lambda: len(js) > n0 + 200, 30.0)   # lockstep steps again
        assert sim.poll() is None and ctrl.poll() is None
    finally:
        if ctrl.poll() is None:
            ctrl.send_signal(signal.SIGCONT)
        stop(ctrl, sim)
        node.destroy_node()


def test_bad_joint_states_are_rejected_with_an_error_and_the_controller_lives(ros, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    node = Listener({"/effort_controller/commands": Float64MultiArray})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    pub = node.create_publisher(JointState, "/joint_states", 10)
    ctrl = node_process("controller_node", _files("nearby_constrained"), [], tmp_path)
    cmds = node.msgs["/effort_controller/commands"]
    names = [f"lwr_joint_{i}" for i in range(1, 8)]
    q0 = [-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0]

    def state(k, position, name=names):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 1 + k // 1000, (k % 1000) * 10**6
        m.name, m.position, m.velocity = list(name), [float(x) for x in position], [0.0] * len(position)
        return m
    try:
        assert spin_until(node, lambda: (pub.publish(state(0, q0)) or bool(cmds)), 60.0)
        n0 = len(cmds)
        for k, msg in enumerate([state(1, [float("nan")] + q0[1:]), state(2, q0[:6], names[:6]),
                                 state(3, [float("inf")] * 7)], start=1):
            pub.publish(msg)
        spin_until(node, lambda: False, 0.5)
        assert len(cmds) == n0                       # no command for a rejected state
        assert spin_until(node, lambda: any(d.status[0].level == DiagnosticStatus.ERROR and
                                            "rejected" in d.status[0].message for d in diags), 5.0)
        assert spin_until(node, lambda: (pub.publish(state(10, q0)) or len(cmds) > n0), 10.0)
        assert ctrl.poll() is None
    finally:
        stop(ctrl)
        node.destroy_node()


def test_a_nan_obstacle_is_rejected_by_the_sim_and_the_controller(ros, tmp_path):
    from rosgraph_msgs.msg import Clock
    node = Listener({"/sim_node/obstacles": PoseArray, "/controller_node/energy": Float64MultiArray,
                     "/clock": Clock})
    pub = node.create_publisher(PointStamped, "/obstacle", LATCHED)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        bodies, energy = node.msgs["/sim_node/obstacles"], node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: bodies and len(energy) > 20 and node.msgs["/clock"], 60.0)
        msg = PointStamped()
        msg.header.frame_id = "lwr_base_link"
        msg.header.stamp = node.msgs["/clock"][-1].clock
        msg.point.x, msg.point.y, msg.point.z = float("nan"), 0.0, 0.25
        pub.publish(msg)
        n0 = len(energy)
        assert spin_until(node, lambda: len(energy) > n0 + 50, 30.0)
        assert sim.poll() is None and ctrl.poll() is None
        assert np.isfinite(bodies[-1].poses[0].position.x)
        assert np.all(np.isfinite(energy[-1].data[:6]))       # distance, S, E_limit still finite
    finally:
        stop(ctrl, sim)
        node.destroy_node()


def test_obstacle_stamps_off_the_controller_clock_are_rejected_with_the_reason(ros, tmp_path):
    """A tracker stamping with the wall clock while the system runs on sim time."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    node = Listener({"/controller_node/energy": Float64MultiArray})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    pub = node.create_publisher(PointStamped, "/obstacle", LATCHED)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 20, 60.0)
        d0 = energy[-1].data[0]
        msg = PointStamped()
        msg.header.frame_id = "lwr_base_link"
        msg.header.stamp = node.get_clock().now().to_msg()          # wall clock: ~1.7e9 s
        msg.point.x, msg.point.y, msg.point.z = 0.5, 0.0, 1.5
        pub.publish(msg)
        assert spin_until(node, lambda: any("off the controller clock" in d.status[0].message
                                            for d in diags if d.status[0].name.endswith("controller")), 10.0)
        assert abs(energy[-1].data[0] - d0) < 0.05                  # the sample was not used
        assert any(d.status[0].level == DiagnosticStatus.WARN for d in diags)
    finally:
        stop(ctrl, sim)
        node.destroy_node()


def test_obstacle_node_started_late_waits_for_the_clock_and_does_not_teleport(ros, tmp_path):
    from rosgraph_msgs.msg import Clock
    node = Listener({"/obstacle": PointStamped, "/clock": Clock})
    files = [DEFAULTS, CONFIG / "nearby_constrained.yaml"]
    sim, ctrl = _system("nearby_constrained", tmp_path)
    obs = None
    try:
        assert spin_until(node, lambda: node.msgs["/clock"] and node.msgs["/clock"][-1].clock.sec >= 1, 60.0)
        obs = node_process("obstacle_node", files, ["use_sim_time:=true", "motion:=approach",
                                                    "end_m:=[0.5, 0.0, 0.35]", "speed_m_s:=0.5"], tmp_path)
        c = node.msgs["/clock"][-1].clock
        t_launch = c.sec + c.nanosec * 1e-9
        pts = node.msgs["/obstacle"]
        assert spin_until(node, lambda: len(pts) > 5, 30.0)
        # (discovery may hide the first samples:) every sample is where a motion that began at
        # or after the node's launch can be, on sim time
        start = np.array([0.6, 1.15, 0.3])
        for m in pts:
            ts = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
            assert ts >= t_launch - 1e-9                              # stamped on sim time
            travelled = np.linalg.norm(np.array([m.point.x, m.point.y, m.point.z]) - start)
            assert travelled <= 0.5 * (ts - t_launch) + 1e-9, (travelled, ts - t_launch)
        # never faster than its speed, between any two samples (a starved node may skip timer
        # periods: the spacing is the stamps', not 1/rate)
        for a, b in zip(pts, pts[1:]):
            step = np.linalg.norm([b.point.x - a.point.x, b.point.y - a.point.y, b.point.z - a.point.z])
            dt = (b.header.stamp.sec - a.header.stamp.sec) + (b.header.stamp.nanosec - a.header.stamp.nanosec) * 1e-9
            assert step <= 0.5 * dt + 1e-9, (step, dt)
    finally:
        stop(*[p for p in (obs, ctrl, sim) if p is not None])
        node.destroy_node()


@pytest.mark.wall_clock
def test_a_restarted_sim_is_detected_and_driven_again(ros, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    node = Listener({"/joint_states": JointState})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    files = _files("free_motion")
    sim, ctrl = _system("free_motion", tmp_path)
    sim2 = None
    try:
        js = node.msgs["/joint_states"]
        assert spin_until(node, lambda: js and js[-1].header.stamp.sec >= 1, 60.0)
        sim.kill()
        sim.wait()
        js.clear()
        sim2 = node_process("sim_node", files, (), tmp_path)

        def restarted_and_driven():   # the new sim's stamps, from 0 past 1 s (the dead sim's last
            starts = [k for k, m in enumerate(js) if m.header.stamp.sec == 0]   # samples may come in late)
            return bool(starts) and any(m.header.stamp.sec >= 1 for m in js[starts[0]:])
        # stamps restart from 0; the controller must answer them, or lockstep never steps
        assert spin_until(node, restarted_and_driven, 60.0), "the controller did not drive the restarted sim"
        assert spin_until(node, lambda: any(kv.key == "sim restarts detected" and kv.value == "1"
                                            for d in diags for kv in d.status[0].values), 20.0), \
            f"restart not reported; controller diagnostics seen: {[d.status[0].message for d in diags][-5:]}"
        assert ctrl.poll() is None
    finally:
        stop(*[p for p in (ctrl, sim2, sim) if p is not None and p.poll() is None])
        node.destroy_node()


def test_two_publishers_on_one_obstacle_topic_are_reported(ros, tmp_path):
    """The README's manual run left obstacle_node running beside the user's own tracker."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rosgraph_msgs.msg import Clock
    node = Listener({"/clock": Clock})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append(m.status[0]) if m.status[0].name.endswith("controller") else None, 10)
    files = _files("nearby_constrained")
    sim, ctrl = _system("nearby_constrained", tmp_path)
    obs = node_process("obstacle_node", files, ["use_sim_time:=true"], tmp_path)
    mine = node.create_publisher(PointStamped, "/obstacle", 10)
    try:
        assert spin_until(node, lambda: node.msgs["/clock"], 60.0)
        msg = PointStamped()
        msg.header.frame_id = "lwr_base_link"
        msg.point.x, msg.point.y, msg.point.z = 0.5, -0.6, 0.3

        def publish_and_check():
            msg.header.stamp = node.msgs["/clock"][-1].clock
            mine.publish(msg)
            return any("2 publishers" in d.message and d.level == DiagnosticStatus.WARN for d in diags)

        def reacquired():   # the interleaved samples' jumps: counted (a later diagnostic under load)
            publish_and_check()
            return any(kv.key == "obstacle reacquisitions" and int(kv.value) > 0 for d in diags for kv in d.values)
        assert spin_until(node, publish_and_check, 20.0)
        assert spin_until(node, reacquired, 20.0)
    finally:
        stop(ctrl, obs, sim)
        node.destroy_node()


def test_live_parameter_changes_are_in_the_bag_and_drawn_as_in_force(ros, tmp_path):
    import subprocess
    import sys
    from energy_safety_controller.bag_io import limits_in_force, read_run
    from energy_safety_controller.params import CONTROLLER, config_from_yaml
    node = Listener({"/controller_node/energy": Float64MultiArray})
    bag = tmp_path / "tuned_bag"
    rec = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.ros.bag_recorder", "--output", str(bag)],
                           stdin=subprocess.DEVNULL, stdout=open(tmp_path / "rec.log", "w"), stderr=subprocess.STDOUT)
    time.sleep(2.0)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 300, 60.0)
        # the recorder (slow to start and to match under load) has written states and the
        # controller's energy before the change: a subscription in the graph is not yet a match
        written = lambda: all(f"first message on {t} written" in (tmp_path / "rec.log").read_text()
                              for t in ("/joint_states", "/controller_node/energy"))
        assert spin_until(node, written, 60.0), (tmp_path / "rec.log").read_text()[-1500:]
        atomic = node.create_client(SetParametersAtomically, "/controller_node/set_parameters_atomically")
        r = _call(node, atomic, SetParametersAtomically.Request(parameters=[_param("safety.E_safe_J", 0.02)]))
        assert r.result.successful
        n0 = len(energy)
        assert spin_until(node, lambda: len(energy) > n0 + 300, 30.0)
    finally:
        stop(ctrl, sim)
        stop(rec)
        node.destroy_node()
    run = read_run(bag)
    changes = [(ts, ch) for ts, ch in run["parameter_events"] if "safety.E_safe_J" in ch]
    assert changes and changes[-1][1]["safety.E_safe_J"] == 0.02
    t_change = changes[-1][0]
    startup = config_from_yaml(_files("stop_before_obstacle"), CONTROLLER)
    lims = limits_in_force(run, startup, run["t"])
    before = [p.E_safe_J for ti, p in zip(run["t"], lims) if ti < t_change]
    after = [p.E_safe_J for ti, p in zip(run["t"], lims) if ti >= t_change]
    assert before and after and set(before) == {0.0} and set(after) == {0.02}, \
        (t_change, len(before), len(after), run["t"][:1], run["t"][-1:])
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.plot_bag", str(bag), "--out", str(tmp_path),
                        "--params", str(CONFIG / "stop_before_obstacle.yaml")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def _lite(*args, timeout=60):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.cli", *args],
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def test_ros2lite_echoes_topics_and_gets_and_sets_parameters(ros, tmp_path):
    import yaml
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        r = _lite("topic", "echo", "/joint_states", "--once", "--field", "position", "--timeout", "60")
        assert r.returncode == 0, r.stderr
        q = yaml.safe_load(r.stdout.split("---")[0])
        assert len(q) == 7 and all(isinstance(x, float) for x in q)
        r = _lite("topic", "echo", "/controller_node/solver", "--once", "--field", "layout.dim.1.label")
        assert r.returncode == 0 and "outcome" in r.stdout
        r = _lite("topic", "hz", "/clock", "--window", "2")
        assert r.returncode == 0 and "average rate" in r.stdout
        r = _lite("param", "get", "controller_node", "safety.d_safe_m")
        assert r.returncode == 0 and yaml.safe_load(r.stdout) == 0.2
        r = _lite("param", "set", "controller_node", "safety.d_max_m", "1.2")
        assert r.returncode == 0 and "successful" in r.stdout
        assert yaml.safe_load(_lite("param", "get", "controller_node", "safety.d_max_m").stdout) == 1.2
        r = _lite("param", "set", "controller_node", "safety.d_max_m", "0.1")   # < d_safe: refused
        assert r.returncode == 1 and "safety.d_safe_m" in r.stderr
        r = _lite("param", "list", "controller_node")
        assert "safety.E_safe_J" in r.stdout.split()
        r = _lite("topic", "echo", "/nonexistent", "--once", "--timeout", "1")
        assert r.returncode == 1 and "not found" in r.stderr and "Traceback" not in r.stderr
    finally:
        stop(ctrl, sim)


@pytest.mark.parametrize("seed", [7, pytest.param(8, marks=pytest.mark.slow)])
def test_parameter_fuzz_every_invalid_request_is_refused_with_a_reason(ros, tmp_path, seed):
    """300 random SetParametersAtomically requests per seed (wrong types, out of range, cross-field,
    read-only, unknown names, switching safety off, mixes): the node answers each as the schema
    says, refusals carry a reason, the running config is what the accepted ones made it (read
    back and seen in telemetry), and the loop keeps running."""
    from energy_safety_controller.params import CONTROLLER, ParameterError, config_from_yaml, runtime_change_refused
    rng = np.random.default_rng(seed)
    node = Listener({"/controller_node/energy": Float64MultiArray})
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    model = config_from_yaml(_files("stop_before_obstacle"), CONTROLLER)
    names = ["safety.E_safe_J", "safety.k_N", "safety.d_safe_m", "safety.d_max_m", "task.kp_position",
             "solver.max_linearisations", "safety.enabled", "safety.indicator", "obstacles.radii_m",
             "control_period_s", "no.such.parameter"]

    plausible = {"safety.E_safe_J": lambda: float(rng.uniform(0, 0.1)), "safety.k_N": lambda: float(rng.uniform(0.1, 1)),
                 "safety.d_safe_m": lambda: float(rng.uniform(0, 0.5)), "safety.d_max_m": lambda: float(rng.uniform(0.6, 2)),
                 "task.kp_position": lambda: float(rng.uniform(100, 1000)),
                 "solver.max_linearisations": lambda: int(rng.integers(5, 50)), "safety.enabled": lambda: True,
                 "safety.indicator": lambda: str(rng.choice(["signed", "unsigned"])),
                 "obstacles.radii_m": lambda: [float(rng.uniform(0.05, 0.2))]}

    def value_for(name):
        if name in plausible and rng.random() < 0.6:
            return plausible[name]()
        kind = rng.integers(6)
        if kind == 0:
            return rng.choice([True, False]).item()
        if kind == 1:
            return int(rng.integers(-5, 50))
        if kind == 2:
            return str(rng.choice(["signed", "unsigned", "fast"]))
        if kind == 3:
            return [float(rng.uniform(0, 0.3))] * int(rng.integers(1, 3))
        return float(rng.choice([rng.uniform(-1, 3), rng.uniform(0, 1e6), 0.0]))

    def msg(name, v):
        pv = ParameterValue()
        if isinstance(v, bool):
            pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, v
        elif isinstance(v, int):
            pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, v
        elif isinstance(v, str):
            pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
        elif isinstance(v, list):
            pv.type, pv.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, v
        else:
            pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, v
        return ParameterMsg(name=name, value=pv)

    types = {"double": float, "int": int, "bool": bool, "string": str, "double_array": list}

    def expected(updates):
        from energy_safety_controller.params import BY_NAME
        for k, v in updates.items():
            spec = BY_NAME.get(k)
            if spec is None or spec.read_only or type(v) is not types[spec.type]:
                return None
        try:
            new = model.replace(updates)
        except ParameterError:
            return None
        return None if runtime_change_refused(model, new) else new

    try:
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 20, 60.0)
        # the requests through a node of their own: spinning the listener took every tick's message
        # between answers (90 000 callbacks, most of the test's time)
        node.destroy_node()
        node = rclpy.create_node("fuzz_caller")
        atomic = node.create_client(SetParametersAtomically, "/controller_node/set_parameters_atomically")
        accepted = refused = 0
        for _ in range(300):
            k = int(rng.integers(1, 4))
            updates = {str(n): value_for(str(n)) for n in rng.choice(names, size=k, replace=False)}
            want = expected(updates)
            r = _call(node, atomic, SetParametersAtomically.Request(
                parameters=[msg(n, v) for n, v in updates.items()]))
            assert r.result.successful == (want is not None), (updates, r.result.reason)
            if want is None:
                assert r.result.reason, updates
                refused += 1
            else:
                model = want
                accepted += 1
        print(f"fuzz: {accepted} accepted, {refused} refused")
        assert accepted >= 15 and refused >= 150
        get_srv = node.create_client(GetParameters, "/controller_node/get_parameters")
        numeric = ["safety.E_safe_J", "safety.k_N", "safety.d_safe_m", "safety.d_max_m", "task.kp_position"]
        g = _call(node, get_srv, GetParameters.Request(names=numeric))
        assert [v.double_value for v in g.values] == [model[n] for n in numeric]
        node.destroy_node()
        node = Listener({"/controller_node/energy": Float64MultiArray})   # a new subscription: ticks after the last change
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 50, 30.0)     # the loop kept running
        lim = EnergyLimitParams(*(model[n] for n in numeric[:4]))
        assert _energy_limit(energy[-1]) == pytest.approx(energy_limit(_field(energy[-1], "distance_m"), lim), abs=1e-12)
        assert sim.poll() is None and ctrl.poll() is None
    finally:
        stop(ctrl, sim)
        node.destroy_node()


def _rss_kb(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


@pytest.mark.wall_clock
def test_an_obstacle_flood_and_duplicated_joint_states_do_not_hurt_the_loop(ros, tmp_path):
    """30 000 obstacle samples as fast as one Python process sends them (tens of kHz), every
    joint_states message published twice: nothing crashes, memory stays bounded, every state is
    answered once (no second command for a state; late answers only after a brake), and the
    newest sample is the one used."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    node = Listener({"/controller_node/energy": Float64MultiArray, "/clock": Clock})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    dup = node.create_publisher(JointState, "/joint_states", 10)
    def republish(m):
        if m.header.frame_id != "dup":          # not our own copy coming back
            m.header.frame_id = "dup"
            dup.publish(m)
    flood = node.create_publisher(PointStamped, "/obstacle", 10)
    sim, ctrl = _system("stop_before_obstacle", tmp_path)
    try:
        energy = node.msgs["/controller_node/energy"]
        assert spin_until(node, lambda: len(energy) > 50 and node.msgs["/clock"], 90.0)
        node.create_subscription(JointState, "/joint_states", republish, 10)   # load on a running loop
        rss0 = _rss_kb(ctrl.pid)
        msg = PointStamped()
        msg.header.frame_id = "lwr_base_link"
        msg.point.x, msg.point.y, msg.point.z = 0.5, 0.0, 0.25      # where the scenario has it
        t0 = time.monotonic()
        for k in range(30000):
            msg.header.stamp = node.msgs["/clock"][-1].clock
            flood.publish(msg)
            if k % 20 == 0:
                rclpy.spin_once(node, timeout_sec=0.0)
        rate = 30000 / (time.monotonic() - t0)
        rss1 = _rss_kb(ctrl.pid)
        msg.point.z = 1.5                                              # the newest sample: far above
        assert spin_until(node, lambda: (setattr(msg.header, "stamp", node.msgs["/clock"][-1].clock)
                                         or flood.publish(msg) or energy[-1].data[0] > 0.9), 30.0)
        print(f"flood: {rate:.0f} samples/s, controller RSS {rss0} -> {rss1} kB")
        assert rss1 - rss0 < 50_000
        def sim_counts():
            d = [d.status[0] for d in diags if d.status[0].name.endswith(": sim")]
            return {kv.key: int(kv.value) for kv in d[-1].values} if d else {}
        # enough steps to judge the answers by: waited for, not timed (a slow hour of this machine
        # under a CPU hog made 478 in a fixed 2 s)
        spin_until(node, lambda: sim_counts().get("steps", 0) > 500, 60.0)
        c = sim_counts()
        # one answer per state: a second answer to a duplicated state would be dropped, hundreds of
        # them; the only drops allowed are late answers to states the sim had already left by
        # braking (a controller stalled > sim.command_timeout_s under the load: the fail-safe)
        assert c["steps"] > 500, c
        assert c["commands_dropped"] <= c["steps_braked"], c
        assert c["steps_commanded"] >= 0.9 * c["steps"], c
        assert sim.poll() is None and ctrl.poll() is None
    finally:
        stop(ctrl, sim)
        node.destroy_node()


TORQUE_LIMIT = np.array([176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0])   # URDF [N·m]
# Documented bound (README faults table). Without the takeover ramp (task.takeover_s) the torque
# stepped by 0.30-0.51 τmax on one joint at the handover (measured): the QP's first answer (its
# ε‖τ‖² null-space optimum) differs from the brake's gravity hold.
RESUME_JUMP_SHARE = 0.05


def torque_shares(states) -> np.ndarray:
    """Per pair of consecutive states and joint: the change of the applied torque [τmax]."""
    effort = np.array([m.effort for m in states])
    return np.abs(np.diff(effort, axis=0)) / TORQUE_LIMIT


@pytest.mark.wall_clock
def test_a_restarted_controller_takes_over_from_the_brake_without_a_torque_jump(ros, tmp_path):
    node = Listener({"/joint_states": JointState, "/sim_node/status": String,
                     "/effort_controller/commands": Float64MultiArray})
    files = _files("free_motion")
    sim, ctrl = _system("free_motion", tmp_path, sim_params=["sim.command_timeout_s:=0.2"])
    ctrl2 = None
    try:
        js, status = node.msgs["/joint_states"], node.msgs["/sim_node/status"]
        assert spin_until(node, lambda: js and np.max(np.abs(js[-1].velocity)) > 0.3, 120.0)
        ctrl.kill()
        ctrl.wait()
        assert spin_until(node, lambda: any("braking" in m.data for m in status), 10.0)

        def at_rest():   # the brake holds a constant torque (a fixed 3 s wait was too short under a CPU hog)
            return len(js) >= 12 and float(np.max(torque_shares(js[-11:]))) <= 1e-6
        assert spin_until(node, at_rest, 60.0)
        n0 = len(js)
        ctrl2 = node_process("controller_node", files, ["use_sim_time:=true"], tmp_path)
        assert spin_until(node, lambda: any("brake released" in m.data for m in status), 60.0)
        # the brake keeps stepping the arm at rest while the new process starts (seconds under
        # load): the task is judged from the release on, not from a count of states after n0
        n1 = len(js)

        def handover_and_half_a_second():   # the first torque change comes hundreds of states after
            s = torque_shares(js[n0 - 10:]).max(axis=1)   # the release (547, 735 seen): not a fixed count after n1
            return len(js) > n1 + 600 and bool(np.any(s > 1e-6)) and len(s) > int(np.argmax(s > 1e-6)) + 500
        assert spin_until(node, handover_and_half_a_second, 60.0), "the new controller never changed the torque"
        seen = js[n0 - 10:]
        shares = torque_shares(seen)                 # per pair of states and joint [τmax]
        steps = shares.max(axis=1)
        # the plant steps between them, from the stamps: 0 a state offered again, 10 the brake's
        # publishes, more where the listener did not get every state
        period_s = load_scenario("free_motion").sim["control_period_s"]
        gaps = np.diff(np.rint([stamp_to_s(m.header.stamp) / period_s for m in seen]).astype(int))
        k0 = int(np.argmax(steps > 1e-6))            # the brake at rest holds a constant torque
        assert steps[:k0].max(initial=0.0) <= 1e-6 and k0 > 0
        window, window_gaps = steps[k0:k0 + 500], gaps[k0:k0 + 500]   # the handover and the takeover ramp (0.5 s)
        assert np.all(window[window_gaps == 0] == 0.0), "a state offered again changed its torque"
        # the step the arm feels: between two consecutive plant steps (a change over several steps,
        # states the listener did not get, is not one torque step)
        per_step = window_gaps == 1
        assert per_step.sum() >= 400, f"only {per_step.sum()} of 500 pairs of states are consecutive plant steps"
        judged = np.where(per_step, window, 0.0)
        i = int(np.argmax(judged))
        jump = float(judged[i])
        joint = int(np.argmax(shares[k0 + i]))
        print(f"resume: handover at state {k0}; largest torque step in the next 0.5 s {jump:.2e} of τmax "
              f"(joint {joint + 1}, {i} states after the handover; {per_step.sum()} of 500 pairs consecutive, "
              f"{int(np.sum(window_gaps > 1))} over several steps, largest {window.max():.2e} of τmax)")
        assert jump <= RESUME_JUMP_SHARE, (f"torque step {jump:.2e} of τmax on joint {joint + 1}, {i} states after "
                                           f"the handover; sim statuses {[m.data for m in status]}")
        # and it drives the task again
        assert spin_until(node, lambda: np.max(np.abs([m.velocity for m in js[n1:]])) > 0.1, 60.0)
    finally:
        stop(*[p for p in (ctrl2, sim) if p is not None])
        node.destroy_node()


def test_the_recorder_writes_what_was_delivered_before_it_was_stopped(ros, tmp_path):
    """A burst published just before Ctrl-C is in the bag: the recorder drains its queue before
    closing (under load the tail of a run, e.g. a last parameter change, used to be lost)."""
    import subprocess
    import sys
    import rclpy.duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import Int32
    bag = tmp_path / "burst_bag"
    rec = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.ros.bag_recorder", "--output", str(bag),
                            "--topics", "/burst"], stdin=subprocess.DEVNULL,
                           stdout=open(tmp_path / "rec.log", "w"), stderr=subprocess.STDOUT)
    node = rclpy.create_node("burst_publisher")
    pub = node.create_publisher(Int32, "/burst", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    try:
        assert spin_until(node, lambda: pub.get_subscription_count() > 0, 60.0), "recorder never subscribed"
        time.sleep(1.0)   # its discovery poll has created the connection
        n = 1000
        for i in range(n):
            pub.publish(Int32(data=i))
        # delivered: acknowledged by the recorder's reader (in its queue, maybe not yet written)
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
        rec.send_signal(__import__("signal").SIGINT)
        assert rec.wait(timeout=30) == 0
    finally:
        stop(rec)
        node.destroy_node()
    with Reader(bag) as r:
        got = sum(1 for _ in r.messages())
    assert got == n, (tmp_path / "rec.log").read_text()[-1500:]


def _cpu_s(pid):
    """User + system CPU time of a process [s] (/proc, clock ticks)."""
    import os
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.wall_clock
@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_an_idle_node_sleeps_and_ctrl_c_ends_it_at_once(ros, tmp_path, executor):
    """No joint_states yet: the controller waits without burning a core (EventsExecutor.spin()
    busy-waits in this Jazzy wheel; our spin loop must not), and SIGINT ends it, exit 0, fast."""
    import signal
    ctrl = node_process("controller_node", _files("nearby_constrained"), [f"ros.executor:={executor}"], tmp_path)
    log = tmp_path / "controller_node.log"
    try:
        t0 = time.monotonic()
        while "controller_node ready" not in log.read_text() and time.monotonic() - t0 < 60.0:
            assert ctrl.poll() is None, log.read_text()
            time.sleep(0.1)
        assert "controller_node ready" in log.read_text()
        time.sleep(1.0)
        cpu0, w0 = _cpu_s(ctrl.pid), time.monotonic()
        time.sleep(3.0)
        share = (_cpu_s(ctrl.pid) - cpu0) / (time.monotonic() - w0)
        assert share < 0.15, f"an idle controller_node ({executor}) uses {share:.0%} of a core"
        t_sig = time.monotonic()
        ctrl.send_signal(signal.SIGINT)
        assert ctrl.wait(timeout=10.0) == 0, log.read_text()
        assert time.monotonic() - t_sig < 2.0
        assert "Traceback" not in log.read_text() and "FATAL" not in log.read_text()
    finally:
        stop(ctrl)
