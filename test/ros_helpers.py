"""Separate-process ROS nodes for the system tests, and an in-test listener."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


def node_process(module, files=(), params=(), log_dir=None):
    cmd = [sys.executable, "-m", f"energy_safety_controller.ros.{module}", "--ros-args"]
    for f in files:
        cmd += ["--params-file", str(f)]
    for p in params:
        cmd += ["-p", p]
    out = open(Path(log_dir) / f"{module}.log", "w") if log_dir else subprocess.DEVNULL
    return subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)


def stop(*procs, timeout=10.0):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def spin_until(node, predicate, timeout, step=0.05):
    """Spin until predicate() holds: each wake-up runs every callback already ready (so that 1 kHz
    topics keep up), stopping at the first empty wait, then waits again for up to `step` s. (It
    used to poll 300 empty waits per wake-up: 0.15 s of a core each time, against the nodes under test.)"""
    from rclpy.executors import ShutdownException, TimeoutException
    executor = rclpy.get_global_executor()
    added = executor.add_node(node)   # False: it was there already, and stays
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < timeout:
            executor.spin_once(timeout_sec=step)
            for _ in range(300):
                try:
                    handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0.0)
                except (TimeoutException, ShutdownException):
                    break
                handler()
                if handler.exception() is not None:
                    raise handler.exception()
            if predicate():
                return True
        return False
    finally:
        if added:
            executor.remove_node(node)


class Listener(Node):
    """Keeps every message of the topics it is given (reliable, KEEP_ALL: none dropped when the
    test process falls behind a 1 kHz topic)."""

    def __init__(self, topics, qos=None):
        super().__init__("test_listener")
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        keep_all = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.msgs = {t: [] for t in topics}
        for topic, msg_type in topics.items():
            self.create_subscription(msg_type, topic, lambda m, t=topic: self.msgs[t].append(m), qos or keep_all)


def isolated_domain(offset: int, counter):
    """A DDS domain of its own for one test (and the node processes it starts): a SIGKILLed node
    stays in its domain's graph until its lease expires, and must not leak into the next."""
    import os
    from conftest import DOMAINS_PER_WORKER
    base = int(os.environ["ROS_DOMAIN_ID"])     # the first of this worker's domains (conftest)
    domain = base + 1 + (7 * next(counter) + offset) % (DOMAINS_PER_WORKER - 1)
    old = os.environ["ROS_DOMAIN_ID"]
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    rclpy.init(domain_id=domain)
    yield
    rclpy.try_shutdown()
    os.environ["ROS_DOMAIN_ID"] = old


def max_q_difference(ros_q: dict, log: dict):
    """(max |q_ros − q_in_process| over the states both have, how many) — ros_q: stamp [ns] → q."""
    import numpy as np
    worst, compared = 0.0, 0
    for t, q in zip(log["t"], log["q"]):
        key = int(round(t * 1e9))
        if key in ros_q:
            worst = max(worst, float(np.max(np.abs(ros_q[key] - q))))
            compared += 1
    return worst, compared
