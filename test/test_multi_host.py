"""Nodes on two hosts: the sim and the controller in two network namespaces joined by a veth pair,
with addresses that exist only there (198.18.0.0/15, the benchmarking range), discovery by
ROS_STATIC_PEERS (automatic discovery on localhost only, which sends no multicast: the veths count
none), UDP only (no shared memory across the namespaces: FASTDDS_BUILTIN_TRANSPORTS=UDPv4).
Lockstep across them equals the in-process run.

Where namespaces cannot be made (not root, no `ip`), the test fails and says why."""
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from energy_safety_controller.experiments import load_scenario
from energy_safety_controller.simulation import run

from energy_safety_controller.ros.bringup import node_cmd

from ros_helpers import CONFIG, ROOT, max_q_difference

DURATION_S = 2.0

LISTENER = r'''
import pathlib, sys, numpy as np, rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("remote_listener")
got = {}
node.create_subscription(JointState, "joint_states",
    lambda m: got.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.position)),
    QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
until_ns = int(float(sys.argv[2]) * 1e9)
while rclpy.ok() and (not got or max(got) < until_ns):
    rclpy.spin_once(node, timeout_sec=0.1)
    if got:
        pathlib.Path(sys.argv[3]).touch()   # matched: the sim's state 0 arrived
keys = sorted(got)
np.savez(sys.argv[1], t_ns=np.array(keys), q=np.array([got[k] for k in keys]))
'''


def _ip(*args, check=True):
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        pytest.fail(f"network namespaces cannot be made here: `ip {' '.join(args)}`: {r.stderr.strip()} "
                    "(the test needs root and iproute2; it never falls back to one host)")
    return r


@pytest.fixture
def two_hosts():
    """Namespaces esc_a/esc_b (per test process) joined by a veth pair: 198.18.<n>.1 and .2."""
    if shutil.which("ip") is None:
        pytest.fail("network namespaces cannot be made here: no `ip` command (iproute2)")
    n = os.getpid() % 250 + 1
    a, b = f"esc_a{os.getpid()}", f"esc_b{os.getpid()}"
    va, vb = f"vea{os.getpid() % 100000}", f"veb{os.getpid() % 100000}"
    addr = {a: f"198.18.{n}.1", b: f"198.18.{n}.2"}
    _ip("netns", "add", a)
    try:
        _ip("netns", "add", b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", a)
        _ip("link", "set", vb, "netns", b)
        for ns, dev in ((a, va), (b, vb)):
            _ip("-n", ns, "addr", "add", f"{addr[ns]}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {"a": a, "b": b, "addr_a": addr[a], "addr_b": addr[b], "dev_a": va, "dev_b": vb}
    finally:
        _ip("netns", "del", a, check=False)
        _ip("netns", "del", b, check=False)


def _in_ns(ns, peer, cmd, log):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=peer,
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", ROS_DOMAIN_ID=os.environ["ROS_DOMAIN_ID"])
    return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)




def _rx(ns, dev):
    """(bytes, multicast packets) received on a link (`ip -s link`: RX bytes packets errors dropped missed mcast)."""
    out = subprocess.run(["ip", "-n", ns, "-s", "link", "show", dev], capture_output=True, text=True).stdout.split("\n")
    i = next(k for k, line in enumerate(out) if line.strip().startswith("RX:"))
    head, row = out[i].split()[1:], out[i + 1].split()
    return int(row[head.index("bytes")]), int(row[head.index("mcast")])


def test_sim_and_controller_on_two_hosts_lockstep_equals_the_in_process_run(two_hosts, tmp_path):
    h = two_hosts
    files = [CONFIG / "defaults.yaml", CONFIG / "nearby_constrained.yaml"]
    listener_py = tmp_path / "listener.py"
    listener_py.write_text(LISTENER)
    states = tmp_path / "states.npz"
    procs = []
    try:
        # host A: the robot (sim) and a listener; host B: the controller, peer A only
        peers_a = h["addr_b"]
        procs.append(_in_ns(h["a"], peers_a, node_cmd("sim_node", files), tmp_path / "sim.log"))
        matched = tmp_path / "listener.matched"
        procs.append(_in_ns(h["a"], peers_a, [sys.executable, str(listener_py), str(states), str(DURATION_S),
                                              str(matched)], tmp_path / "listener.log"))
        # the listener has the sim's state 0 (re-announced until the first command) before the
        # controller starts: a fixed wait missed the first 23 steps once under a CPU hog
        t0 = time.monotonic()
        while not matched.exists():
            assert procs[1].poll() is None, (tmp_path / "listener.log").read_text()
            assert time.monotonic() - t0 < 60.0, "the listener got no joint_states in 60 s: " + \
                (tmp_path / "sim.log").read_text()[-400:]
            time.sleep(0.05)
        procs.append(_in_ns(h["b"], h["addr_a"], node_cmd("controller_node", files, ["use_sim_time:=true"]),
                            tmp_path / "controller.log"))
        try:
            procs[1].wait(timeout=240)
        except subprocess.TimeoutExpired:
            pytest.fail("the two-host lockstep run did not reach 2 s of sim time in 240 s; logs: " +
                        " | ".join((tmp_path / f).read_text()[-400:] for f in ("sim.log", "controller.log")))
        rx, mcast = _rx(h["a"], h["dev_a"])
        mcast += _rx(h["b"], h["dev_b"])[1]
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    z = np.load(states)
    ros_q = dict(zip(z["t_ns"].tolist(), z["q"]))
    log = run(load_scenario("nearby_constrained", DURATION_S), progress=False)["log"]
    worst, compared = max_q_difference(ros_q, log)
    missing = [k for k, t in enumerate(log["t"]) if int(round(t * 1e9)) not in ros_q]
    assert compared >= 1990, (compared, "steps missing at the listener:", missing[:5], "…", missing[-5:])
    assert worst <= 1e-9, f"max |q_two_hosts − q_in_process| = {worst:.3e} rad"
    # the commands came over the veth: host A received at least one UDP datagram per step
    assert rx > 2000 * 100, f"only {rx} bytes arrived on {h['dev_a']}"
    assert mcast == 0, f"{mcast} multicast packets crossed the veth pair"
