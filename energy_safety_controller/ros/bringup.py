"""bringup: what `ros2 launch` would do here — sim, controller, obstacle/human node(s), optional recorder.

Each node is a separate process. Progress is printed from /clock. --composed puts the sim and the
controller into one process, control_node (its loop in the robot's process, as ros2_control_node):
with --realtime at the period's rate against the wall clock, without it as fast as it can go
(deterministic); it writes every period to --plant-log for the judge, and its own end (the
duration reached) ends the run. With --composed --realtime the loop's CPU is kept for it
(--loop-cpu): the loop on one CPU, bringup and every node it starts on the others. A node that dies does not take
the robot down (launch's default): its death is reported, the others run on — a dead controller
leaves the sim braking under its watchdog — and with --respawn the controller is started again
(launch's respawn=True; it takes over from the brake). Only the sim's death ends the run. At the
end (sim time reached, or Ctrl-C) the nodes get SIGINT and are waited for; the exit status is
non-zero if any node died.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..configs import CONTACT_SCENARIOS, HUMAN_SCENARIOS, SCENARIOS, config_dir
from ..params import BY_NAME, CONTROLLER, composed_yaml, load_yaml


PROGRESS_POLL_S = 0.05   # bringup reads the sim clock (progress, end of run) this often
STALL_S = 5.0            # a dead controller and a sim clock standing still this long [s wall]: the run ends


def node_cmd(module: str, param_files, extra=()) -> list[str]:
    cmd = [sys.executable, "-m", f"energy_safety_controller.ros.{module}", "--ros-args"]
    for f in param_files:
        cmd += ["--params-file", str(f)]
    for e in extra:
        cmd += ["-p", e]
    return cmd


def fast_mode_warning(files, ctrl: dict) -> str | None:
    """Why a composed run in fast mode misjudges this scenario's moving inputs (None: it has none):
    the helper nodes stamp on the /clock control_node publishes, and a loop that does not sleep
    runs ahead of them."""
    moving = [name for name, on in (
        ("obstacle_node", bool(ctrl["obstacles.names"]) and load_yaml(files, "obstacle_node").get("motion", "static") != "static"),
        ("human_node", bool(ctrl["human.keypoint_count"]))) if on]
    if not moving:
        return None
    return (f"--composed without --realtime steps the robot as fast as it goes, ahead of {' and '.join(moving)} "
            "(they publish on the /clock it publishes): their samples reach the loop late in robot time, so what "
            "the arm does near them is not what it would do live; use --realtime, or the DDS lockstep path "
            "(without --composed)")


def loop_cpu_plan(allowed, requested: str, user_affinity) -> tuple[list[int], list[int]] | str:
    """--composed --realtime: (the loop's CPUs, every other process's CPUs), or why nothing is pinned.
    `allowed`: the CPUs bringup may use; `requested`: --loop-cpu (auto: the last of them; off; or a CPU
    number); `user_affinity`: cpu_affinity as the params files set it (kept for the loop if set)."""
    allowed = sorted(int(c) for c in allowed)
    if requested == "off":
        return "--loop-cpu off"
    if user_affinity:
        loop = sorted(int(c) for c in user_affinity)
        if requested != "auto" and loop != [int(requested)]:
            raise ValueError(f"--loop-cpu {requested} and the params' cpu_affinity {loop} disagree; give one")
    elif requested == "auto":
        loop = allowed[-1:]
    else:
        loop = [int(requested)]
    if not set(loop) <= set(allowed):
        raise ValueError(f"--loop-cpu / cpu_affinity {loop}: not among this process's CPUs {allowed}")
    others = [c for c in allowed if c not in loop]
    if not others:
        return f"only CPU(s) {allowed} here: nothing left for the other nodes"
    return loop, others


def _loop_cpu_arg(text: str) -> str:
    if text in ("auto", "off") or (text.isdigit() and int(text) < 1024):
        return text
    raise argparse.ArgumentTypeError(f"expected auto, off or a CPU number, got '{text}'")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bringup", description=__doc__)
    ap.add_argument("--scenario", choices=SCENARIOS + HUMAN_SCENARIOS + CONTACT_SCENARIOS, help="scenario (config/NAME.yaml)")
    ap.add_argument("--params", action="append", default=[], type=Path, help="extra params file(s)")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--bag", type=Path, help="record a rosbag2 (MCAP) here")
    ap.add_argument("--realtime", action="store_true",
                    help="sim in real-time mode (default lockstep); with --composed: the loop against the wall clock (default: fast)")
    ap.add_argument("--composed", action="store_true",
                    help="the sim and the controller in one process (control_node), the loop in the robot's process")
    ap.add_argument("--plant-log", type=Path, help="--composed: control_node writes every period here (.npz)")
    ap.add_argument("--no-obstacle-node", action="store_true",
                    help="obstacles (and the person's keypoints) come from your own node(s)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit [s]")
    ap.add_argument("--respawn", action="store_true",
                    help="restart the controller when it dies (launch's respawn=True); the exit status stays non-zero")
    ap.add_argument("--loop-cpu", type=_loop_cpu_arg, default="auto",
                    help="--composed --realtime: the CPU kept for the 1 kHz loop (control_node's cpu_affinity); "
                         "bringup and every node it starts run on the others (auto: the last CPU, or the params' "
                         "cpu_affinity if set; off: no pinning)")
    a = ap.parse_args(argv)
    for f in a.params:
        if not f.is_file():
            ap.error(f"--params {f}: no such file")
    if a.duration is not None and not a.duration > 0:
        ap.error(f"--duration must be > 0 s, got {a.duration}")
    if a.timeout is not None and not a.timeout > 0:
        ap.error(f"--timeout must be > 0 s, got {a.timeout}")
    if a.plant_log is not None and not a.composed:
        ap.error("--plant-log needs --composed (a DDS run is judged from its --bag)")
    if a.bag is not None and a.bag.exists():
        ap.error(f"--bag {a.bag} exists; rosbag2 writes a new directory")
    cdir = config_dir()
    files = [cdir / "defaults.yaml"] + ([cdir / f"{a.scenario}.yaml"] if a.scenario else []) + a.params
    duration = a.duration or float(load_yaml(files, "bringup").get("duration_s", 10.0))
    # which helper nodes to start, from the files as written (the nodes validate their parameters
    # themselves and die with the reason, which bringup reports)
    raw = load_yaml(files, CONTROLLER)
    ctrl = {k: raw.get(k, BY_NAME[k].default) for k in ("obstacles.names", "human.keypoint_count")}
    sim_extra = ["sim.mode:=realtime"] if a.realtime else []
    if a.composed and not a.realtime and not a.no_obstacle_node and (why := fast_mode_warning(files, ctrl)):
        print(f"[bringup] warning: {why}", flush=True)
    robot = "control_node" if a.composed else "sim_node"
    scratch = None          # --composed: control_node's parameter file, removed at the end
    if a.composed:
        import tempfile
        scratch = Path(tempfile.mkdtemp(prefix="bringup_"))
        composed = scratch / "control_node.yaml"
        composed.write_text(composed_yaml(files))
        composed_extra = [f"loop.mode:={'realtime' if a.realtime else 'fast'}", f"loop.duration_s:={duration}"]
        if a.plant_log is not None:
            composed_extra.append(f"loop.plant_log_path:={a.plant_log.resolve()}")
    if a.composed and a.realtime:   # the loop's CPU kept for it (bringup's children inherit its affinity)
        user = load_yaml([composed], "control_node").get("cpu_affinity") or []
        try:
            plan = loop_cpu_plan(os.sched_getaffinity(0), a.loop_cpu, user)
        except ValueError as e:
            import shutil
            shutil.rmtree(scratch, ignore_errors=True)
            ap.error(str(e))
        if isinstance(plan, str):
            print(f"[bringup] the loop's CPU is not kept for it ({plan})", flush=True)
        else:
            loop_cpus, others = plan
            composed_extra.append(f"cpu_affinity:=[{','.join(map(str, loop_cpus))}]")
            os.sched_setaffinity(0, others)
            print(f"[bringup] the loop on CPU {', '.join(map(str, loop_cpus))}, bringup and the other nodes on "
                  f"CPU {', '.join(map(str, others))} (--loop-cpu off: no pinning)", flush=True)
    procs: dict[str, subprocess.Popen] = {}
    env = dict(os.environ)

    cmds: dict[str, list[str]] = {}

    def start(name, cmd):
        cmds[name] = cmd
        procs[name] = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL)
        print(f"[bringup] started {name} (pid {procs[name].pid})", flush=True)

    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    rclpy.init(args=["bringup"])
    node = Node("bringup")
    sim_t = [0.0]
    # progress only: the newest /clock, read at PROGRESS_POLL_S (not woken by each 1 kHz step)
    newest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(Clock, "/clock", lambda m: sim_t.__setitem__(0, m.clock.sec + m.clock.nanosec * 1e-9),
                             newest)
    failed = []
    interrupted = [False]
    signal.signal(signal.SIGINT, lambda *_: interrupted.__setitem__(0, True))
    try:
        if a.bag:
            start("bag_recorder", [sys.executable, "-m", "energy_safety_controller.ros.bag_recorder",
                                   "--output", str(a.bag), "--ros-args", "-p", "use_sim_time:=false"])
        if not a.composed:
            start("sim_node", node_cmd("sim_node", files, sim_extra))
        if not a.no_obstacle_node and ctrl["obstacles.names"]:
            start("obstacle_node", node_cmd("obstacle_node", files, ["use_sim_time:=true"]))
        if not a.no_obstacle_node and ctrl["human.keypoint_count"]:
            start("human_node", node_cmd("human_node", files, ["use_sim_time:=true"]))
        time.sleep(2.0 if a.bag else 0.5)  # recorder subscribed before the first step
        if a.composed:
            start("control_node", node_cmd("control_node", [composed], composed_extra))
        else:
            # a lockstep sim never holds a command: no hold check to label it with
            start("controller_node", node_cmd("controller_node", files, ["use_sim_time:=true"] +
                                              ([] if a.realtime else ["command.hold_check:=false"])))
        wall0 = time.monotonic()
        last = -1.0
        moved = (sim_t[0], wall0)   # (sim t, wall time when it last changed)
        while sim_t[0] < duration and not interrupted[0]:
            time.sleep(PROGRESS_POLL_S)
            rclpy.spin_once(node, timeout_sec=0.0)
            if sim_t[0] != moved[0]:
                moved = (sim_t[0], time.monotonic())
            elif failed and "controller_node" not in procs and time.monotonic() - moved[1] > STALL_S:
                print(f"[bringup] sim time has not moved for {STALL_S:g} s and no controller runs "
                      "(a lockstep sim waits for its first command): ending", flush=True)
                break
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if a.composed and "control_node" in dead and procs["control_node"].returncode == 0:
                sim_t[0] = max(sim_t[0], duration)   # it reached loop.duration_s: the run's end
                break
            if dead:
                failed += dead
                print(f"[bringup] node(s) died: {', '.join(f'{n} (exit {procs[n].returncode})' for n in dead)}"
                      + ("" if robot in dead else "; the others run on (a dead controller: the sim brakes)"),
                      flush=True)
                if robot in dead:
                    break                     # the robot itself is gone
                for n in dead:
                    if n == "controller_node" and a.respawn:
                        start(n, cmds[n])     # respawn: it takes over from the brake
                    else:
                        del procs[n]
            wall = time.monotonic() - wall0
            if wall - last >= 2.0:
                last = wall
                rate = sim_t[0] / wall if wall > 0 else 0.0
                print(f"[bringup] sim t = {sim_t[0]:6.2f} / {duration:.1f} s   wall {wall:6.1f} s   "
                      f"({rate:.2f}x real time)", flush=True)
            if a.timeout and wall > a.timeout:
                print(f"[bringup] wall-clock timeout {a.timeout} s", flush=True)
                failed.append("timeout")
                break
    finally:
        # the sim-time helpers while the sim still runs (no sample stamped after its last state),
        # then the plant, so that it does not brake for the controller's exit, then the rest
        order = ["obstacle_node", "human_node", "sim_node", "control_node", "controller_node", "bag_recorder"]
        for name in order:
            p = procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    failed.append(f"{name} (killed)")
        node.destroy_node()
        rclpy.try_shutdown()
        if scratch is not None:
            import shutil
            shutil.rmtree(scratch, ignore_errors=True)
    status = "interrupted" if interrupted[0] else ("FAILED: " + ", ".join(failed) if failed else "done")
    print(f"[bringup] {status} at sim t = {sim_t[0]:.2f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
