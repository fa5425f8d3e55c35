"""End to end: bringup with a bag; the bag read back by two independent readers; plot_bag; colcon."""
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest
import yaml

from energy_safety_controller.bag_io import plant_log, read_run
from energy_safety_controller.params import CONTROLLER, SIM, config_from_yaml
from energy_safety_controller.safety import EnergyLimitParams, energy_limit

from ros_helpers import CONFIG, ROOT

MOVING = Path(__file__).resolve().parent / "moving_obstacle.yaml"

# lockstep runs (they wait for each other): with the in-process tests; the real-time ones: `ros`
SCENARIO_FILES = [CONFIG / "defaults.yaml", CONFIG / "stop_before_obstacle.yaml"]


@pytest.fixture(scope="module")
def stop_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bringup")
    bag = out / "stop_bag"
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario",
                        "stop_before_obstacle", "--duration", "5.5", "--bag", str(bag), "--timeout", "240"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    print(r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0, r.stdout[-2000:]
    assert "[bringup] sim t =" in r.stdout  # progress was printed
    return bag


def test_bag_shows_the_energy_limit_held_and_the_arm_rested_at_d_safe(stop_bag):
    ctrl, sim = config_from_yaml(SCENARIO_FILES, CONTROLLER), config_from_yaml(SCENARIO_FILES, SIM)
    run = read_run(stop_bag)
    log = plant_log(run, ctrl, sim)      # from /joint_states and /obstacle, measured in a plant replica
    assert log["t"][-1] >= 5.4
    lim = EnergyLimitParams(ctrl["safety.E_safe_J"], ctrl["safety.k_N"], ctrl["safety.d_safe_m"],
                            ctrl["safety.d_max_m"])
    d, S = log["distance"][:, 0], log["indicator"][:, 0]
    E = np.array([energy_limit(x, lim) for x in d])
    assert np.max(S - E) <= 1e-4
    assert abs(d[-1] - 0.2) <= 5e-3 and np.min(d) >= 0.199
    last = log["t"] >= log["t"][-1] - 0.5
    assert np.max(np.linalg.norm(log["ee_velocity"][last], axis=1)) < 1e-3
    assert len(run["obstacles"]) > 0    # /obstacle was recorded


def test_bag_metadata_is_mcap_with_definitions_and_offered_qos(stop_bag):
    meta = yaml.safe_load((stop_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for name in ("/joint_states", "/effort_controller/commands", "/obstacle", "/clock",
                 "/controller_node/energy"):  # the controller's topics appeared after recording began
        assert name in topics and topics[name]["message_count"] > 0, name
        assert topics[name]["topic_metadata"]["offered_qos_profiles"], name
    assert topics["/obstacle"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] in (1, "transient_local")


def test_second_reader_mcap_ros2_support_agrees_with_rosbags(stop_bag):
    from mcap_ros2.reader import read_ros2_messages
    mcap_file = next(stop_bag.glob("*.mcap"))
    second = {}
    for m in read_ros2_messages(str(mcap_file), topics=["/joint_states"]):
        st = m.ros_msg.header.stamp
        second.setdefault(st.sec * 10**9 + st.nanosec, np.array(m.ros_msg.position))
    run = read_run(stop_bag)
    assert len(second) == len(run["t"])                 # the same states, deduplicated by stamp
    for t, q in zip(run["t"], run["q"]):                 # and every one of them equal
        assert np.array_equal(second[int(round(t * 1e9))], q), t


def test_plot_bag_draws_the_figure(stop_bag, tmp_path):
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.plot_bag", str(stop_bag), "--out",
                        str(tmp_path), "--params", str(CONFIG / "stop_before_obstacle.yaml")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    png = tmp_path / "stop_bag.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


@pytest.mark.parametrize("kernels", ["reused", pytest.param("compiled", marks=pytest.mark.slow)])
def test_colcon_build_gives_the_layout_ros2_run_needs(tmp_path, kernels):
    """colcon build of a copy of the package: the ament_python layout, the console scripts, the
    compiled kernels in the install space, and `ros2 run`'s command from there.
    - compiled (make test-all): colcon's build compiles the kernels, unoptimised (CFLAGS=-O0, gcc's
      last -O wins; src/arm_model.cpp: 55 s of g++ against 82 s);
    - reused (make test): make install's kernels are put in colcon's build space newer than their
      sources, so that setuptools' build_ext finds them up to date (150 s of a 2-core CI run less);
      colcon then installs them like any it built.
    What the kernels compute is make install's optimised build's, tested everywhere else."""
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.skip("colcon not installed (make install brings it)")
    src = tmp_path / "src"
    shutil.copytree(ROOT, src / "energy_safety_controller",
                    ignore=shutil.ignore_patterns(".venv", ".git", "results", "*.egg-info", "build", "install", "log",
                                                  "*.so"))   # the kernels: built by colcon, not copied
    if kernels == "reused":
        built = sorted((ROOT / "energy_safety_controller").glob("_*.so"))
        assert [p.name.split(".")[0] for p in built] == ["_arm_model", "_tick_kernels"], built
        lib = tmp_path / "build/energy_safety_controller/build" / \
            f"lib.{sysconfig.get_platform()}-{sys.implementation.cache_tag}" / "energy_safety_controller"
        lib.mkdir(parents=True)
        for so in built:
            shutil.copyfile(so, lib / so.name)   # a new mtime: newer than every source
    r = subprocess.run([str(colcon), "build", "--base-paths", str(src), "--build-base", str(tmp_path / "build"),
                        "--install-base", str(tmp_path / "install")], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600, env=dict(os.environ, CFLAGS="-O0"))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    prefix = tmp_path / "install" / "energy_safety_controller"
    assert (prefix / "share/ament_index/resource_index/packages/energy_safety_controller").exists()
    share = prefix / "share/energy_safety_controller"
    assert (share / "package.xml").exists() and (share / "urdf/kuka_lwr4.urdf").exists()
    assert {p.name for p in (share / "config").glob("*.yaml")} >= {"defaults.yaml", "stop_before_obstacle.yaml"}
    exes = {"controller_node", "sim_node", "obstacle_node", "bag_recorder", "plot_bag", "bringup", "paper_experiments"}
    lib = prefix / "lib/energy_safety_controller"
    assert {p.name for p in lib.iterdir()} >= exes
    assert all(os.access(lib / e, os.X_OK) for e in exes)
    # what `ros2 run energy_safety_controller paper_experiments` runs, from the install space
    site = next((prefix / "lib").glob("python3*/site-packages"))
    installed = sorted(site.glob("energy_safety_controller/_*.so"))
    assert [p.name.split(".")[0] for p in installed] == ["_arm_model", "_tick_kernels"], "kernels not installed"
    same = [p.read_bytes() == (ROOT / "energy_safety_controller" / p.name).read_bytes() for p in installed]
    assert same == [kernels == "reused"] * 2, same   # reused: make install's; compiled: colcon's own -O0 build
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))
    r = subprocess.run([str(lib / "paper_experiments"), "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--scenario" in r.stdout, r.stderr
    r = subprocess.run([sys.executable, "-c", "from energy_safety_controller.experiments import config_dir;"
                        "print(config_dir())"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == str(share / "config"), r.stdout + r.stderr


def test_bringup_exits_non_zero_when_a_node_dies(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller_node:\n  ros__parameters:\n    safety:\n      d_safe_m: 2.0\n")  # > d_max
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", "free_motion",
                        "--params", str(bad), "--duration", "2", "--timeout", "60"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "controller_node" in r.stdout and "died" in r.stdout


@pytest.mark.slow   # 39 s of phase 1: make test-all (test_bag_io replays the same approach in make test)
def test_a_moving_obstacle_run_through_ros_is_measured_right_from_its_bag(tmp_path):
    """bringup with obstacle_node in approach mode; the replay interpolates the 100 Hz samples:
    S stays within E_limit on solved ticks (today's figures showed 12 J where the run kept 0.1 J);
    the ticks where the obstacle's declared bounds alone exceed E_limit yield, judged from the bag
    as in process (the other pairs' S, the tip's own approach against the brake law)."""
    from energy_safety_controller.metrics import status_metrics
    extra = MOVING
    bag = tmp_path / "moving_bag"
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario",
                        "nearby_constrained", "--params", str(extra), "--duration", "3.0", "--bag", str(bag),
                        "--timeout", "240"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:]
    files = [CONFIG / "defaults.yaml", CONFIG / "nearby_constrained.yaml", extra]
    ctrl, sim = config_from_yaml(files, CONTROLLER), config_from_yaml(files, SIM)
    run = read_run(bag)
    log = plant_log(run, ctrl, sim)
    assert len(run["obstacles"]) > 100 and "outcome" in log
    moved = np.linalg.norm(log["obstacles"][-1, 0] - log["obstacles"][0, 0])
    assert moved > 0.5                                       # it really approached
    lim = EnergyLimitParams(ctrl["safety.E_safe_J"], ctrl["safety.k_N"], ctrl["safety.d_safe_m"],
                            ctrl["safety.d_max_m"])
    E = np.array([energy_limit(d, lim) for d in log["distance"][:, 0]])
    solved, yielding = log["outcome"] == 0, log["outcome"] == 4
    assert (solved | yielding).sum() > 0.8 * len(solved) and solved.sum() > 0.2 * len(solved)
    excess = (log["indicator"][:, 0] - E)[solved]
    assert np.max(excess) <= 1e-4, np.max(excess)
    assert np.max(np.abs(log["indicator"][:, 0])) < 1.0
    m, _ = status_metrics(log, lim)
    assert yielding.any() and (m["max_energy_excess_yielding_J"] or 0.0) <= 1e-4
    assert m["yielding_speed_growth_m_s"] <= m["yielding_speed_tol_m_s"], m


def test_ros2lite_bag_info_lists_the_topics(stop_bag):
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.cli", "bag", "info", str(stop_bag)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "/joint_states | sensor_msgs/msg/JointState" in r.stdout and "/parameter_events" in r.stdout


def test_bringup_human_reaches_in_protects_every_link_and_records_the_person(tmp_path):
    """The person through ROS: human_node's PoseArray, the sim's capsules and per-link contacts,
    the controller's whole-arm rows; judged from the bag in a replica (bag_io.arm_log)."""
    from energy_safety_controller.bag_io import arm_log
    from energy_safety_controller.experiments import limit_params, load_scenario
    from energy_safety_controller.metrics import whole_arm_metrics
    bag = tmp_path / "human_bag"
    # 5 s: the walk up and the reach in (in process: 1870 ticks within d_max, 1496 yielding)
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario",
                        "human_reaches_in", "--duration", "5.0", "--bag", str(bag), "--timeout", "400"],
                       cwd=ROOT, capture_output=True, text=True, timeout=480)
    print(r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0, r.stdout[-2000:]
    scn = load_scenario("human_reaches_in", 5.0)
    run = read_run(bag)
    assert len(run["keypoints"]) > 100 and run["link_contacts"]
    log = arm_log(run, scn.controller, scn.sim)
    m = whole_arm_metrics(log, limit_params(scn.controller))
    near = np.any(np.isfinite(log["distance"]) & (log["distance"] <= 0.6), axis=1)
    assert near.sum() > 1000                        # the person came within d_max of the arm
    assert m["max_energy_excess_solved_J"] <= 1e-4
    # every tick judged from the bag, robot-centred: the relaxed ticks' held rows by the robot's
    # share, the yielding ticks' other pairs by S and their yielding pairs (flagged per pair in
    # ~/energy) by the robot's share (the growth of the arm's approach along the true normal is
    # reported, not bounded here: the 30 Hz keypoint tracker's normal is not the true one)
    assert m["max_robot_share_excess_relaxed_J"] is None or m["max_robot_share_excess_relaxed_J"] <= 1e-4
    assert (m["max_energy_excess_yielding_J"] or 0.0) <= 1e-4
    assert (m["max_robot_share_excess_yielding_J"] or 0.0) <= 1e-4
    assert np.isfinite(m["yielding_speed_growth_m_s"])
    assert np.any(log["outcome"] == 4) and np.any(log["yielding"][log["outcome"] == 4])
    # `obstacles.names: []` honoured: no phantom unseen obstacle holding the arm in conservative mode
    assert np.sum(log["outcome"] == 0) > 0.5 * len(log["outcome"])


def test_a_bringup_ends_without_the_sim_braking_for_a_missing_controller(stop_bag):
    """Shutdown order: the plant stops first. Before, the controller was stopped first and a slow
    exit (> sim.command_timeout_s) left the sim braking with no controller: an ERROR in every
    run's log, and a tail of braked states in the bag that the metrics then judged."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(stop_bag) as r:
        status = [ts.deserialize_cdr(raw, c.msgtype).data
                  for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/sim_node/status"])]
    assert not any("braking" in s for s in status), status


def _bringup_and_kill_the_controller(tmp_path, respawn: bool, kill_at_s: float = 2.0, duration_s: float = 6.0,
                                     stop_after_takeover_s: float | None = None):
    """bringup free_motion with a bag; SIGKILL the controller once the sim passed `kill_at_s`.
    `stop_after_takeover_s`: end the run (SIGINT to bringup) once the sim ran that long after a
    new controller took over from the brake (sim_node's "brake released")."""
    import re
    import signal
    bag = tmp_path / "kill_bag"
    cmd = [sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", "free_motion",
           "--duration", str(duration_s), "--bag", str(bag), "--timeout", "200"] + (["--respawn"] if respawn else [])
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, pid, killed, released, t_takeover, stopped = [], None, None, False, None, False
    for line in p.stdout:
        out.append(line)
        m = re.search(r"started controller_node \(pid (\d+)\)", line)
        if m and pid is None:
            pid = int(m.group(1))
        released |= killed is not None and "brake released" in line
        m = re.search(r"sim t =\s+([\d.]+)", line)
        if m and float(m.group(1)) >= kill_at_s and killed is None and pid is not None:
            os.kill(pid, signal.SIGKILL)
            killed = float(m.group(1))        # sim time when the kill was sent
        elif m and released and stop_after_takeover_s is not None and not stopped:
            if t_takeover is None:
                t_takeover = float(m.group(1))    # the first progress line after the takeover
            elif float(m.group(1)) >= t_takeover + stop_after_takeover_s:
                p.send_signal(signal.SIGINT)
                stopped = True
    p.wait(timeout=60)
    text = "".join(out)
    print(text[-3000:])
    assert killed is not None, text[-2000:]
    return p.returncode, text, read_run(bag), killed


# make test-all (24 s of the serial wall-clock phase); in make test: the respawn test below kills the
# controller through bringup too, test_ros_system's watchdog test brakes the arm to rest, and a node that
# dies at start is named with a non-zero exit (test_bringup_exits_non_zero_when_a_node_dies)
@pytest.mark.slow
@pytest.mark.wall_clock   # the sim brakes against the wall clock
def test_a_killed_controller_leaves_the_sim_braking_the_arm_to_rest_and_bringup_reports_it(tmp_path):
    """launch's default: a node that dies does not take the robot down. The sim keeps publishing
    to the end of the run, its watchdog brakes the arm to rest within sim.command_timeout_s +
    0.5 s of the last command, and bringup names the death and exits non-zero."""
    code, text, run, _ = _bringup_and_kill_the_controller(tmp_path, respawn=False)
    assert code != 0 and "died: controller_node" in text and "the others run on" in text
    t, qd = run["t"], run["qd"]
    assert t[-1] >= 5.9                                   # the robot did not vanish
    t_last_cmd = max(t[k] for k in range(len(t)) if np.all(np.isfinite(run["tau_cmd"][k]))) if len(t) else 0
    rest = t >= t_last_cmd + 0.5 + 0.5
    assert rest.sum() > 20, (t_last_cmd, t[-1])   # under the brake the sim publishes once per batch of steps
    assert np.max(np.abs(qd[rest])) <= 1e-2, np.max(np.abs(qd[rest]))


@pytest.mark.wall_clock   # the sim brakes against the wall clock
def test_with_respawn_a_killed_controller_is_started_again_and_the_task_resumes(tmp_path):
    # killed in the first leg: the new controller starts its pick-and-place from where the
    # brake left the arm, and drives it on. The sim brakes in real time while the new process
    # starts (3–8 s of wall time on a loaded machine): the run ends 3 s of sim after the takeover
    code, text, run, t_kill = _bringup_and_kill_the_controller(tmp_path, respawn=True, kill_at_s=0.4,
                                                               duration_s=40.0, stop_after_takeover_s=3.0)
    assert code != 0 and text.count("started controller_node") == 2
    t, qd = run["t"], run["qd"]
    commanded = np.all(np.isfinite(run["tau_cmd"]), axis=1)
    after = np.flatnonzero((t >= t_kill + 0.5) & commanded)    # answered by the new controller
    assert len(after) > 200 and t[after[-1]] - t[after[0]] > 2.0
    # on task again, measured on the arm: the new controller drives the tip to the first waypoint
    from energy_safety_controller.dynamics import RobotModel
    ctrl = config_from_yaml([CONFIG / "defaults.yaml", CONFIG / "free_motion.yaml"], CONTROLLER)
    waypoint = np.asarray(ctrl["trajectory.waypoints_m"][:3], float)
    robot = RobotModel(CONFIG.parent / "urdf" / "kuka_lwr4.urdf", run["names"])
    miss = []
    for i in after[::10]:
        robot.update(run["q"][i], np.zeros(7))
        miss.append(float(np.linalg.norm(robot.frame_kinematics(robot.frame_id("lwr_ee")).position - waypoint)))
    print(f"after the respawn: closest to waypoint 0 {min(miss) * 1e3:.1f} mm (first {miss[0] * 1e3:.0f} mm), "
          f"max |q̇| {np.max(np.abs(qd[after])):.3f} rad/s")
    # the kill is sent from bringup's progress lines (every 2 s of wall time): on a slow run it lands
    # late in the first leg, the arm already near the waypoint; only an early kill leaves it far
    assert min(miss) <= 0.01
    assert miss[0] > 0.02 or t_kill > 0.8, (miss[0], t_kill)
    assert np.max(np.abs(qd[after])) > 0.05             # the new controller drives the arm, not the brake


@pytest.mark.slow   # ~2 min of wall time for 7 s of lockstep: make test-all
def test_unseen_hand_over_dds_lockstep_is_judged_from_its_bag(tmp_path):
    """unseen_hand with the sim and the controller as separate DDS nodes (lockstep), judged from
    the bag alone: sim_node's contact force on the hand nobody publishes, and the contact view of
    each tick in ~/solver. The same targets as in process: detected within 10 ms of the first
    touch, reacted to in that tick, the first episode over 20 N for at most 0.15 s."""
    from energy_safety_controller.bag_io import contact_log
    from energy_safety_controller.experiments import load_scenario
    from energy_safety_controller.metrics import contact_metrics
    from energy_safety_controller.dynamics import RobotModel
    bag = tmp_path / "hand_bag"
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", "unseen_hand",
                        "--duration", "7.0", "--bag", str(bag), "--timeout", "300"],
                       cwd=ROOT, capture_output=True, text=True, timeout=360)
    assert r.returncode == 0, r.stdout[-2000:]
    scn = load_scenario("unseen_hand", 7.0)
    log = contact_log(read_run(bag), scn.controller, scn.sim)
    robot = RobotModel(CONFIG.parent / "urdf" / "kuka_lwr4.urdf", scn.controller["joint_names"])
    m = contact_metrics(log, list(log["body_names"]).index("hand"), 140.0, robot.velocity_limit)
    print(m)
    assert m["peak_force_N"] > 100.0 and m["detection_delay_s"] <= 0.010 and m["reaction_same_tick"], m
    assert m["force_over_20N_first_episode_s"] <= 0.15 and m["max_joint_speed_over_limit"] <= 1.06, m


def test_a_composed_bringup_runs_the_robot_process_and_leaves_no_temporary_files(tmp_path):
    """bringup --composed (fast mode): control_node's run to its end, its plant log written, and the
    composed parameter file it made for control_node removed afterwards (TMPDIR: this test's own)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    log = tmp_path / "run.npz"
    r = subprocess.run([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario", "nearby_constrained",
                        "--composed", "--duration", "1.0", "--plant-log", str(log), "--timeout", "120"],
                       cwd=ROOT, capture_output=True, text=True, timeout=180, env=dict(os.environ, TMPDIR=str(tmp)))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "[bringup] done" in r.stdout
    from energy_safety_controller.run_log import load_run
    assert len(load_run(log)["t"]) >= 990
    assert not [p.name for p in tmp.iterdir() if p.name.startswith("bringup_")], list(tmp.iterdir())


def _affinities(pid: int) -> dict[int, tuple[str, list[int]]] | None:
    """{pid: (command line, CPUs)} of bringup (`pid`) and what it started, if the loop's process
    and at least three others are all there; else None."""
    try:
        snap = {k: (c, sorted(os.sched_getaffinity(k))) for k, c in _descendants(pid).items()}
        snap[pid] = ("bringup", sorted(os.sched_getaffinity(pid)))
    except OSError:            # one of them ended between the listing and the query
        return None
    loops = [k for k, (c, _) in snap.items() if "energy_safety_controller.robot_process" in c]
    return snap if len(loops) == 1 and len(snap) >= 4 else None


def _descendants(pid: int) -> dict[int, str]:
    """Every process under `pid` (from /proc), with its command line."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = {}, [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            try:
                out[c] = (Path("/proc") / str(c) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            todo.append(c)
    return out


@pytest.mark.wall_clock
def test_a_realtime_composed_bringup_keeps_a_cpu_for_the_loop(tmp_path):
    """bringup --composed --realtime: the loop's process on the last CPU (control_node's
    cpu_affinity), bringup itself and every other process it started on the other CPUs; with
    --loop-cpu off nothing is pinned. On a single CPU it says why it keeps none."""
    import time
    cpus = sorted(os.sched_getaffinity(0))
    for way in ("auto", "off"):
        p = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.ros.bringup", "--scenario",
                              "nearby_constrained", "--composed", "--realtime", "--duration", "4.0", "--timeout", "60",
                              "--loop-cpu", way], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seen = {}
        try:
            # every process's affinity, sampled while the loop runs, until bringup ends: the last
            # sample with the loop and the others, well past the loop's start-up (where it pins
            # itself: seconds on a slow machine)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and p.poll() is None:
                snap = _affinities(p.pid)
                if snap is not None:
                    seen = snap
                time.sleep(0.2)
            out = p.communicate(timeout=90)[0]
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        assert p.returncode == 0, out[-2000:]
        assert seen, "the loop's process never showed up"
        loop = {k: a for k, (c, a) in seen.items() if "robot_process" in c}
        rest = {k: a for k, (c, a) in seen.items() if "robot_process" not in c}
        assert len(loop) == 1 and len(rest) >= 3, seen   # bringup, control_node, obstacle_node (and more)
        if way == "off" or len(cpus) < 2:
            assert all(a == cpus for _, a in seen.values()), seen
            assert "the loop's CPU is not kept for it" in out
        else:
            assert list(loop.values()) == [cpus[-1:]], seen
            assert all(a == cpus[:-1] for a in rest.values()), seen
            assert f"[bringup] the loop on CPU {cpus[-1]}" in out
