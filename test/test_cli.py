"""Command-line behaviour of every executable: --help, bad arguments in one line, clean Ctrl-C."""
import signal
import subprocess
import sys
import time

import pytest

from ros_helpers import CONFIG, ROOT

NODES = ["controller_node", "sim_node", "obstacle_node"]


def _run(args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("node", NODES)
def test_nodes_print_help_and_exit(node):
    r = _run([f"energy_safety_controller.ros.{node}", "--help"])
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout and "parameters" in r.stdout
    assert ("rate_hz" if node == "obstacle_node" else "control_period_s") in r.stdout
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("node", NODES)
def test_a_missing_params_file_is_one_line_and_non_zero(node):
    r = _run([f"energy_safety_controller.ros.{node}", "--ros-args", "--params-file", "/nonexistent.yaml"])
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "/nonexistent.yaml" in r.stderr


@pytest.mark.parametrize("args", [["--params", "/nonexistent.yaml"], ["--duration", "-1"],
                                  ["--duration", "0"]])
def test_bringup_refuses_bad_arguments_before_starting_anything(args):
    r = _run(["energy_safety_controller.ros.bringup", *args])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "started" not in r.stdout
    assert "error:" in r.stderr


def test_bringup_is_a_launcher_that_loads_no_core_and_no_simulator():
    """bringup starts processes: the controller, the plant and PyBullet are loaded by the nodes it
    starts, not by the launcher first (each bringup paid a second of CPU for them before)."""
    heavy = ["energy_safety_controller.controller", "energy_safety_controller.simulation", "pybullet", "pinocchio"]
    r = subprocess.run([sys.executable, "-c", "import sys, energy_safety_controller.ros.bringup\n"
                        f"print([m for m in {heavy!r} if m in sys.modules])"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


def test_a_lockstep_sim_node_loads_no_controller_and_no_qp():
    """The plant's node builds its plant from plant.py alone: the controller, the QP and SciPy
    are the controller's (they cost each sim's start about a second before)."""
    heavy = ["energy_safety_controller.controller", "energy_safety_controller.qp", "scipy", "osqp"]
    code = ("import sys, rclpy\nfrom energy_safety_controller.ros.sim_node import SimNode\nrclpy.init()\n"
            f"node = SimNode()\nprint([m for m in {heavy!r} if m in sys.modules])\nnode.plant.close()\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


def test_control_nodes_ros_side_takes_the_robots_periods_without_loading_the_core(tmp_path):
    """control_node with the robot in its own process: its ROS side imports and unpickles whole
    periods (a whole-arm tick's telemetry, its pair table and contact view) with no model, solver
    or plant loaded (they cost each start a second and each Ctrl-C 0.2 s of teardown before)."""
    import pickle  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415

    from energy_safety_controller.controller import SafetyController  # noqa: PLC0415
    from energy_safety_controller.experiments import load_scenario  # noqa: PLC0415
    from energy_safety_controller.human_motion import ScriptedPerson  # noqa: PLC0415
    from energy_safety_controller.records import Period  # noqa: PLC0415
    scn = load_scenario("human_reaches_in", 1.0)
    ctrl = SafetyController(scn.controller)
    person = ScriptedPerson(scn.human)
    q, qd = np.asarray(scn.sim["initial_positions_rad"], float), np.zeros(7)
    for k in range(5):   # the person reaching in: pairs within d_max
        ctrl.set_keypoints(person.keypoints(person.t_reached + 0.01 * k), 0.01 * k)
        _, tel = ctrl.compute(0.01 * k, q, qd, np.zeros(7))
    assert len(tel.pairs) > 0 and tel.contact is not None
    frame = tmp_path / "periods.pickle"
    frame.write_bytes(pickle.dumps([pickle.dumps([Period(0.04, q, qd, np.zeros(7), "commanded", np.zeros(7),
                                                         telemetry=tel)])]))
    heavy = ["energy_safety_controller.controller", "energy_safety_controller.qp",
             "energy_safety_controller.control_loop", "energy_safety_controller.dynamics", "pinocchio", "pybullet",
             "scipy", "osqp"]
    code = ("import pickle, sys\nimport energy_safety_controller.ros.control_node\n"
            "from energy_safety_controller.robot_process import unpickle_periods\n"
            f"(p,) = unpickle_periods(pickle.loads(open({str(frame)!r}, 'rb').read()))\n"
            "print(p.kind, len(p.telemetry.pairs), type(p.telemetry.contact).__name__)\n"
            f"print([m for m in {heavy!r} if m in sys.modules])\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[-2] == f"commanded {len(tel.pairs)} ContactState", r.stdout
    assert lines[-1] == "[]", r.stdout


def test_plot_bag_on_a_missing_bag_is_one_line():
    r = _run(["energy_safety_controller.plot_bag", "/nonexistent_bag", "--out", "/tmp/x"])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no such bag" in r.stderr


@pytest.mark.wall_clock
@pytest.mark.parametrize("node", ["controller_node", "sim_node"])
def test_ctrl_c_exits_cleanly_without_a_traceback(node, tmp_path):
    """SIGINT while running (the sim stepping under commands, the controller with timers)."""
    files = [CONFIG / "defaults.yaml", CONFIG / "free_motion.yaml"]
    from ros_helpers import node_process
    procs = [node_process(n, files, ["use_sim_time:=true"] if n == "controller_node" else [], tmp_path)
             for n in ("sim_node", "controller_node")]
    try:
        time.sleep(6.0)
        target = procs[0] if node == "sim_node" else procs[1]
        target.send_signal(signal.SIGINT)
        assert target.wait(timeout=20) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(timeout=20)
    log = (tmp_path / f"{node}.log").read_text()
    assert "Traceback" not in log and "RCLError" not in log, log[-2000:]


@pytest.mark.wall_clock
def test_bag_recorder_stops_cleanly_on_ctrl_c(tmp_path):
    bag = tmp_path / "bag"
    p = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.ros.bag_recorder", "--output", str(bag)],
                         cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=20)
    assert p.returncode == 0 and "Traceback" not in err, err
    assert "wrote" in out and (bag / "metadata.yaml").exists()


def test_bringup_warns_when_fast_mode_runs_ahead_of_moving_inputs():
    """--composed without --realtime: a person (human_node) or a moving obstacle publishes on the
    /clock control_node publishes, and the loop runs ahead of it; bringup says so. Static
    obstacles give the same run as in process: no warning."""
    from energy_safety_controller.ros.bringup import fast_mode_warning  # noqa: PLC0415
    from energy_safety_controller.params import BY_NAME, CONTROLLER, load_yaml  # noqa: PLC0415

    def warning(*names):
        files = [CONFIG / "defaults.yaml"] + [CONFIG / f"{n}.yaml" if "/" not in n else ROOT / n for n in names]
        raw = load_yaml(files, CONTROLLER)
        return fast_mode_warning(files, {k: raw.get(k, BY_NAME[k].default)
                                         for k in ("obstacles.names", "human.keypoint_count")})
    assert warning("nearby_constrained") is None and warning("collision_constrained") is None
    assert "ahead of human_node" in warning("human_reaches_in")
    assert "ahead of obstacle_node" in warning("nearby_constrained", "test/moving_obstacle.yaml")


def test_the_loop_cpu_plan_keeps_a_cpu_for_the_loop_and_the_rest_for_the_nodes():
    from energy_safety_controller.ros.bringup import loop_cpu_plan
    assert loop_cpu_plan({0, 1}, "auto", []) == ([1], [0])
    assert loop_cpu_plan({0, 1, 2, 3}, "auto", []) == ([3], [0, 1, 2])
    assert loop_cpu_plan({0, 1, 2, 3}, "1", []) == ([1], [0, 2, 3])
    assert loop_cpu_plan({0, 1, 2, 3}, "auto", [2, 3]) == ([2, 3], [0, 1])   # the params' cpu_affinity wins
    assert loop_cpu_plan({0, 1}, "off", [1]) == "--loop-cpu off"
    assert "nothing left" in loop_cpu_plan({0}, "auto", [])
    with pytest.raises(ValueError, match="not among"):
        loop_cpu_plan({0, 1}, "5", [])
    with pytest.raises(ValueError, match="disagree"):
        loop_cpu_plan({0, 1, 2}, "1", [2])
    assert loop_cpu_plan({0, 1, 2}, "2", [2]) == ([2], [0, 1])


def test_bringup_refuses_a_bad_loop_cpu_before_starting_anything():
    r = _run(["energy_safety_controller.ros.bringup", "--loop-cpu", "last"])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "started" not in r.stdout
    assert "--loop-cpu" in r.stderr and "expected auto, off or a CPU number" in r.stderr
    r = _run(["energy_safety_controller.ros.bringup", "--scenario", "free_motion", "--composed", "--realtime",
              "--loop-cpu", "1023"])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "started" not in r.stdout
    assert "not among this process's CPUs" in r.stderr
