"""control_node: the controller in the robot's process, over real DDS for everything but the loop."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PointStamped, PoseArray, Pose
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from rosgraph_msgs.msg import Clock

from energy_safety_controller.bag_io import plant_log
from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.params import composed_yaml
from energy_safety_controller.ros.ros_common import LATCHED, s_to_stamp
from energy_safety_controller.run_log import load_run
from energy_safety_controller.safety import EnergyLimitParams, energy_limit
from energy_safety_controller.simulation import run

from ros_helpers import CONFIG, ROOT, Listener, isolated_domain, spin_until, stop

_DOMAINS = iter(range(1000))


@pytest.fixture
def ros():
    yield from isolated_domain(101, _DOMAINS)


def control_node(tmp_path, scenario, params=(), prefix=()):
    files = [CONFIG / "defaults.yaml", CONFIG / f"{scenario}.yaml"]
    yml = tmp_path / "control_node.yaml"
    yml.write_text(composed_yaml(files))
    cmd = [*prefix, sys.executable, "-m", "energy_safety_controller.ros.control_node", "--ros-args",
           "--params-file", str(yml)]
    for p in params:
        cmd += ["-p", p]
    log = tmp_path / "control_node.log"
    return subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=open(log, "w"),
                            stderr=subprocess.STDOUT), log


def wait_ready(proc, log, timeout=60.0):
    t0 = time.monotonic()
    while "control_node ready" not in log.read_text():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() - t0 < timeout, log.read_text()
        time.sleep(0.05)


def _param(name, value):
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)))


def test_fast_mode_equals_the_in_process_run(ros, tmp_path):
    """loop.mode fast, static obstacle (nearby_constrained): the plant log's states equal
    simulation.run's to 1e-9 rad, and so do each period's torque and the tick's telemetry that
    crossed the pipe with it (the pair's slack, the observer's residual: a period pickled after
    later ticks ran must still carry its own); every period answered by its own tick."""
    proc, log = control_node(tmp_path, "nearby_constrained",
                             ["loop.mode:=fast", "loop.duration_s:=2.0", f"loop.plant_log_path:={tmp_path / 'run.npz'}"])
    assert proc.wait(timeout=120) == 0, log.read_text()
    r = load_run(tmp_path / "run.npz")
    ref = run(load_scenario("nearby_constrained", 2.0), progress=False)["log"]
    assert len(r["q"]) == len(ref["q"]) == 2000
    assert np.max(np.abs(r["q"][1:] - ref["q"][:-1])) <= 1e-9      # plant log: state before each step
    assert np.max(np.abs(r["tau_cmd"] - ref["tau_cmd"])) <= 1e-9
    slack = np.array([e["slack_J"] for e in r["energy_telemetry"]])
    assert slack.shape == ref["predicted_excess"].shape and np.max(np.abs(slack - ref["predicted_excess"])) <= 1e-9
    assert np.max(np.abs(r["contact_view"][:, :7] - ref["contact_residual"])) <= 1e-9
    assert set(r["kind"]) == {"commanded"}


@pytest.mark.wall_clock
def test_parameters_and_an_obstacle_from_another_process_reach_the_loop_whole(ros, tmp_path):
    """Real time. This process hammers three safety parameters between two consistent sets
    (atomically) and publishes an obstacle far from where the node started it. Every tick's
    E_limit(d) is that of one set, never a mix (a half-applied config would mix them); both sets
    reach the loop; the obstacle does too, and the plant (the replica, from the recorded samples)
    measures the distance the controller used. The run lasts until every request is answered,
    then 1 s of robot time more, then SIGINT (60 s at most): under load (another test's worker
    on the other core) 40 of the 60 answers came within a fixed 14 s run, and the last set was
    never applied. At a 2 ms period: the subject is the hand-over, not the deadline, and where
    the Python tick takes most of 1 ms (a 2-core machine of this kind) every 1 ms period overran,
    braked, and no tick was left to judge (make bench (h) measures the 1 kHz loop)."""
    path = tmp_path / "run.npz"
    proc, log = control_node(tmp_path, "nearby_constrained",
                             ["control_period_s:=0.002", "loop.duration_s:=60.0", f"loop.plant_log_path:={path}",
                              "obstacles.max_speed_m_s:=[2.0]", "obstacles.max_acceleration_m_s2:=[10.0]"])
    node = rclpy.create_node("hammer")
    now = [0.0]
    node.create_subscription(Clock, "/clock", lambda m: now.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9), 10)
    pub = node.create_publisher(PointStamped, "obstacle", LATCHED)
    cli = node.create_client(SetParametersAtomically, "/control_node/set_parameters_atomically")
    sets = [(0.01, 0.44, 0.8), (0.03, 0.9, 0.7)]
    try:
        wait_ready(proc, log)
        assert cli.wait_for_service(timeout_sec=30.0)
        assert spin_until(node, lambda: now[0] > 0.2, 30.0)
        obstacle = np.array([0.5, 0.0, 1.3])   # 0.8–1.1 m from the path: inside both sets' working zone
        futures = []
        for k in range(60):
            E, kN, ds = sets[k % 2]
            futures.append(cli.call_async(SetParametersAtomically.Request(parameters=[
                _param("safety.E_safe_J", E), _param("safety.k_N", kN), _param("safety.d_safe_m", ds)])))
            m = PointStamped()
            m.header.frame_id = "lwr_base_link"
            s_to_stamp(now[0], m.header.stamp)
            m.point.x, m.point.y, m.point.z = map(float, obstacle)
            pub.publish(m)
            spin_until(node, lambda: futures[-1].done(), 5.0, step=0.02)
            time.sleep(0.05)
        # every request answered; under a CPU hog the loop leaves the executor little time, and an
        # answer can come later than the pacing's 5 s (what is judged is that none mixes sets)
        spin_until(node, lambda: all(f.done() for f in futures), 30.0, step=0.02)
        assert all(f.done() for f in futures), [k for k, f in enumerate(futures) if not f.done()]
        assert all(f.result().result.successful for f in futures), [f.result().result.reason for f in futures]
        answered = now[0]
        assert spin_until(node, lambda: now[0] > answered + 1.0, 30.0), "the loop stopped"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, log.read_text()
    finally:
        stop(proc)
        node.destroy_node()
    r = load_run(path)
    stats = r["loop_stats"]
    assert stats["commanded"] > 0.5 * stats["periods"], stats    # answers to judge: the loop kept its period
    # the sets differ only in the working zone: the arm stayed there (an arm thrown off its task,
    # as the relaxed rows of a never-seen obstacle that may move at 2 m/s once did, leaves it)
    late = [e["distance_m"][0] for e in r["energy_telemetry"] if e["t_s"][0] > r["obstacles"][0][1]]
    assert np.mean(np.asarray(late) < 1.5) > 0.9, np.percentile(late, [5, 50, 95])
    seen = set()
    for e in r["energy_telemetry"]:
        d, lim = np.asarray(e["distance_m"]), np.asarray(e["energy_limit_J"])
        ok = [k for k, (E, kN, ds) in enumerate(sets)
              if np.allclose(lim, energy_limit(d, EnergyLimitParams(E, kN, ds, 1.5)), rtol=0, atol=1e-12)]
        assert ok, f"t = {e['t_s'][0]:.3f} s: E_limit {lim} at d {d} is no set's, a mix"
        if len(ok) == 1:
            seen.add(ok[0])
    assert seen == {0, 1}
    assert len(r["parameter_events"]) == 60
    # the obstacle reached the loop: the controller's distance is the plant's, from the recorded samples
    assert len(r["obstacles"]) >= 50
    scn = load_scenario("nearby_constrained")
    sim = scn.sim
    log_p = plant_log(r, scn.controller, sim)
    t_ctrl = np.array([e["t_s"][0] for e in r["energy_telemetry"]])
    d_ctrl = np.array([e["distance_m"][0] for e in r["energy_telemetry"]])
    late = t_ctrl > r["obstacles"][5][1]
    i = np.searchsorted(log_p["t"], t_ctrl[late] + 1e-3 - 1e-9)
    keep = i < len(log_p["t"])
    gap = np.abs(log_p["distance"][i[keep], 0] - d_ctrl[late][keep])
    assert np.median(gap) < 2e-3, np.median(gap)          # one step of motion apart
    # and not where the node started it: the replica with the obstacle left at its initial position
    # measures other distances than the controller used, by far more than the true obstacle's
    # replica does (how much more depends on where the arm went: under a CPU hog it brakes more,
    # and both points were 0.06 m apart in its distances)
    still = plant_log(dict(r, obstacles=[(r["obstacles"][0][0], r["obstacles"][0][1], np.array([0.6, 1.15, 0.3]))]),
                      scn.controller, sim)
    still_gap = np.median(np.abs(still["distance"][i[keep], 0] - d_ctrl[late][keep]))
    assert still_gap > 10 * max(float(np.median(gap)), 1e-3), (still_gap, np.median(gap))


@pytest.mark.wall_clock
def test_malformed_inputs_are_refused_in_the_executor_and_never_reach_the_loop(ros, tmp_path):
    """NaN and infinite points, a foreign frame, a stale stamp, and target poses in a foreign frame,
    with the unset (0, 0, 0, 0) quaternion and with a NaN position: refused with a reason in the
    executor thread (the node's rejection count), never handed to the loop (its tracks count no
    rejection, the task never leaves its reference), the loop runs on."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    path = tmp_path / "run.npz"
    proc, log = control_node(tmp_path, "nearby_constrained", ["loop.duration_s:=6.0", f"loop.plant_log_path:={path}"])
    node = Listener({"/diagnostics": DiagnosticArray, "/clock": Clock})
    pub = node.create_publisher(PointStamped, "obstacle", 10)
    targets = node.create_publisher(PoseStamped, "control_node/target_pose", 10)
    try:
        wait_ready(proc, log)
        assert spin_until(node, lambda: len(node.msgs["/clock"]) > 10, 30.0)
        t = node.msgs["/clock"][-1].clock
        for frame, xyz, w in (("world", (0.0, 0.6, 0.2), 1.0), ("lwr_base_link", (0.0, 0.6, 0.2), 0.0),
                              ("lwr_base_link", (float("nan"), 0.6, 0.2), 1.0)):
            m = PoseStamped()         # far from the task's path: were one tracked, the PD error would saturate
            m.header.frame_id = frame
            m.pose.position.x, m.pose.position.y, m.pose.position.z = xyz
            m.pose.orientation.w = w
            targets.publish(m)
        for xyz, frame, dt in (((float("nan"), 0.0, 0.3), "lwr_base_link", 0.0), ((float("inf"), 0.0, 0.3), "lwr_base_link", 0.0),
                               ((0.6, 1.15, 0.3), "world", 0.0), ((0.6, 1.15, 0.3), "lwr_base_link", 50.0)):
            m = PointStamped()
            m.header.frame_id = frame
            s_to_stamp(t.sec + t.nanosec * 1e-9 + dt, m.header.stamp)
            m.point.x, m.point.y, m.point.z = xyz
            pub.publish(m)
        def refused():
            for d in node.msgs["/diagnostics"]:
                for st in d.status:
                    kv = {v.key: v.value for v in st.values}
                    if "inputs rejected" in kv:
                        return kv
            return None
        assert spin_until(node, lambda: refused() is not None and refused()["inputs rejected"] ==
                          "{'malformed': 5, 'off_clock_or_frame': 2}", 20.0), refused() and refused()["inputs rejected"]
        kv = refused()
        assert "obstacle rejected_nonfinite" not in kv          # the loop's track never saw them
        assert proc.wait(timeout=60) == 0, log.read_text()
    finally:
        stop(proc)
        node.destroy_node()
    text = log.read_text()
    assert "non-finite sample" in text and "frame 'world' rejected" in text   # the next of each: throttled
    assert "target pose: frame 'world' rejected" in text
    r = load_run(path)
    assert len(r["t"]) >= 5900 and np.all(np.isfinite(r["q"]))
    err = np.array([s["position_error_m"] for s in r["solver"]], float)
    # no target was tracked: one far from the path would put the PD's error (unsaturated) over the
    # saturation, 0.05 m, at once; on its reference it stays under (1e-5 m in process; about 1e-2 m in
    # real time where periods are missed and braked, on a slow machine)
    assert np.nanmax(err) < 0.05, np.nanmax(err)


@pytest.mark.wall_clock
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_and_sigterm_end_the_loop_quietly_within_half_a_second(ros, tmp_path, sig):
    proc, log = control_node(tmp_path, "nearby_constrained")
    try:
        wait_ready(proc, log)
        time.sleep(1.5)
        t0 = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=10.0)
        elapsed = time.monotonic() - t0
    finally:
        stop(proc)
    text = log.read_text()
    assert code == 0, text
    assert elapsed < 0.5, f"{sig.name}: {elapsed:.2f} s to exit"
    assert "Traceback" not in text and "error" not in text.lower()


@pytest.mark.wall_clock
def test_a_refused_sched_fifo_warns_once_and_the_loop_runs(ros, tmp_path):
    """Without CAP_SYS_NICE (capsh drops it; RLIMIT_RTPRIO is 0) SCHED_FIFO is refused: one warning
    naming thread_priority, and the loop runs its periods."""
    if subprocess.run(["sh", "-c", "command -v capsh"], capture_output=True).returncode != 0:
        pytest.fail("capsh is needed to drop CAP_SYS_NICE for this test (package libcap2-bin)")
    path = tmp_path / "run.npz"
    proc, log = control_node(tmp_path, "nearby_constrained",
                             ["loop.duration_s:=2.0", f"loop.plant_log_path:={path}", "thread_priority:=60"],
                             prefix=["capsh", "--drop=cap_sys_nice", "--", "-c", 'exec "$0" "$@"'])
    assert proc.wait(timeout=60) == 0, log.read_text()
    text = log.read_text()
    assert text.count("SCHED_FIFO refused") == 1, text
    assert len(load_run(path)["t"]) >= 1990


def test_a_keypoint_frame_from_another_process_reaches_the_loop(ros, tmp_path):
    """human_reaches_in's person, one frame (standing beside the arm) published from this process
    at 30 Hz (wall clock, stamped with the node's /clock): the loop builds the person's capsules in the plant and the controller's pairs from it;
    the replica (bag_io.arm_log, from the recorded frames) measures the distances the controller used.
    The run lasts until 2 s of robot time after this process has discovered the loop's subscription:
    Fast DDS's discovery of a process started beside it takes up to ~2 s when the first
    announcements cross (measured), longer than a 2 s fast-mode run."""
    from energy_safety_controller.bag_io import arm_log
    from energy_safety_controller.human_motion import ScriptedPerson
    scn = load_scenario("human_reaches_in")
    kp = ScriptedPerson(_human_cfg()).keypoints(6.0)      # reaching in beside the arm
    path = tmp_path / "run.npz"
    # fast: at 1 kHz this machine's whole-arm tick misses most periods (Performance (h)), and a
    # missed period's answer, with its telemetry, is dropped; 60 s of robot time at most
    proc, log = control_node(tmp_path, "human_reaches_in", ["loop.mode:=fast", "loop.duration_s:=60.0",
                                                            f"loop.plant_log_path:={path}"])
    node = rclpy.create_node("person")
    now = [0.0]
    node.create_subscription(Clock, "/clock", lambda m: now.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9), 10)
    pub = node.create_publisher(PoseArray, "human/keypoints", 10)
    matched_at = None                          # robot time when the loop's subscription was discovered
    try:
        wait_ready(proc, log)
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 30.0:
            rclpy.spin_once(node, timeout_sec=1 / 30)
            if now[0] <= 0.0:
                continue
            if matched_at is None and pub.get_subscription_count() > 0:
                matched_at = now[0]
            if matched_at is not None and now[0] - matched_at >= 2.0:
                break
            m = PoseArray()
            m.header.frame_id = "lwr_base_link"
            s_to_stamp(now[0], m.header.stamp)
            for p in kp:
                pose = Pose()
                pose.position.x, pose.position.y, pose.position.z = map(float, p)
                m.poses.append(pose)
            pub.publish(m)
        assert matched_at is not None and proc.poll() is None, (matched_at, log.read_text())
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, log.read_text()
    finally:
        stop(proc)
        node.destroy_node()
    r = load_run(path)
    assert len(r["keypoints"]) >= 30
    segments = set(scn.controller["human.segment_names"])
    seen = [e for e in r["energy_telemetry"] if any("/" in n and n.split("/")[1] in segments for n in e["pairs"])
            and np.all(np.isfinite(e["distance_m"]))]
    assert len(seen) > 500, len(seen)
    judged = arm_log(r, scn.controller, scn.sim, workers=2)
    index = {n: k for k, n in enumerate(judged["pair_names"])}
    gaps = []
    for e in seen[::25]:
        i = int(np.searchsorted(judged["t"], e["t_s"][0] + 1e-3 - 1e-9))
        if i >= len(judged["t"]):
            continue
        for name, d, margin in zip(e["pairs"], e["distance_m"], e["position_margin_m"]):
            k = index.get(name)      # the controller's distance is shrunk by the track's position margin
            if k is not None and np.isfinite(judged["distance"][i, k]):
                gaps.append(abs(judged["distance"][i, k] - (d + margin)))
    assert len(gaps) > 20 and np.median(gaps) < 2e-3, (len(gaps), np.median(gaps) if gaps else None)


def _human_cfg():
    from energy_safety_controller.params import HUMAN, config_from_yaml
    return config_from_yaml([CONFIG / "defaults.yaml", CONFIG / "human_reaches_in.yaml"], HUMAN)


def test_unseen_hand_in_the_robots_process(ros, tmp_path):
    """unseen_hand through control_node (fast mode): the same trajectory as in process to 1e-9 rad,
    and judged from the plant log's contact forces, the hand found within 10 ms and reacted to in
    that tick."""
    from energy_safety_controller.contact_experiment import plant_log_contact
    from energy_safety_controller.metrics import contact_metrics
    proc, log = control_node(tmp_path, "unseen_hand",
                             ["loop.mode:=fast", "loop.duration_s:=7.0", f"loop.plant_log_path:={tmp_path / 'run.npz'}"])
    assert proc.wait(timeout=180) == 0, log.read_text()
    r = load_run(tmp_path / "run.npz")
    ref = run(load_scenario("unseen_hand", 7.0), progress=False)
    assert np.max(np.abs(r["q"][1:] - ref["log"]["q"][:-1])) <= 1e-9
    hand = list(r["body_names"]).index("hand")
    m = contact_metrics(plant_log_contact(r), hand, 140.0, ref["controller"].robot.velocity_limit)
    assert m["peak_force_N"] > 200.0 and m["detection_delay_s"] <= 0.010 and m["reaction_same_tick"], m
    assert m["force_over_20N_first_episode_s"] <= 0.15, m


def _robot_process(pid):
    """The pid of control_node's robot process (its child running robot_process)."""
    for _ in range(200):
        try:
            kids = open(f"/proc/{pid}/task/{pid}/children").read().split()
        except FileNotFoundError:
            kids = []
        for k in kids:
            try:
                if "energy_safety_controller.robot_process" in open(f"/proc/{k}/cmdline").read():
                    return int(k)
            except FileNotFoundError:
                pass
        time.sleep(0.05)
    raise AssertionError(f"control_node {pid} has no robot process")


def _gone(pid, timeout_s):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            state = open(f"/proc/{pid}/stat").read().split(")")[-1].split()[0]
        except FileNotFoundError:
            return True
        if state == "Z":          # exited, not yet reaped by its parent
            return True
        time.sleep(0.02)
    return False


@pytest.mark.wall_clock
def test_the_robot_process_goes_with_a_sigkilled_control_node(ros, tmp_path):
    """loop.host process: SIGKILL control_node and its robot process does not run on as an orphan
    (PR_SET_PDEATHSIG; its input pipe closing ends it too)."""
    proc, log = control_node(tmp_path, "nearby_constrained")
    try:
        wait_ready(proc, log)
        child = _robot_process(proc.pid)
        proc.kill()
        proc.wait(timeout=10)
        assert _gone(child, 2.0), f"robot process {child} still runs after its control_node was killed"
    finally:
        stop(proc)


@pytest.mark.wall_clock
def test_a_robot_process_that_dies_is_reported_and_control_node_exits_non_zero(ros, tmp_path):
    """SIGKILL the robot process: control_node names the fault in one line and ends with exit 1,
    after writing the plant log of the periods it had."""
    path = tmp_path / "run.npz"
    proc, log = control_node(tmp_path, "nearby_constrained", [f"loop.plant_log_path:={path}"])
    try:
        wait_ready(proc, log)
        time.sleep(1.0)
        os.kill(_robot_process(proc.pid), signal.SIGKILL)
        code = proc.wait(timeout=20)
    finally:
        stop(proc)
    text = log.read_text()
    assert code == 1, text
    assert "the robot side failed: the robot's process ended without a word (exit code -9)" in text, text
    assert "Traceback" not in text
    assert len(load_run(path)["t"]) > 100
