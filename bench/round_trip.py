"""The bare DDS + rclpy round trip: two minimal nodes in two processes, ping-pong at a fixed rate.

The pinging process publishes a 7-double Float64MultiArray on a wall timer (the controller's QoS:
reliable, depth 1 on the subscriber side); the other process (`--pong`) republishes each one at
once. No model, no sim, no work: what any pair of Python ROS 2 processes on this machine needs
to talk back and forth (make bench, (g)). Prints one JSON line of round-trip percentiles [µs].
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="round_trip", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds of pinging (default 20)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="pings per second (default 1000)")
    ap.add_argument("--executor", choices=("single_threaded", "events"), default="single_threaded",
                    help="rclpy executor of both sides (as ros.executor; default single_threaded)")
    ap.add_argument("--pong", action="store_true", help="be the echoing side (started by the pinging side)")
    a = ap.parse_args(argv)
    import rclpy  # noqa: PLC0415
    from std_msgs.msg import Float64MultiArray  # noqa: PLC0415
    from energy_safety_controller.ros.ros_common import RELIABLE, STATE_SUB, make_executor  # noqa: PLC0415
    rclpy.init()
    if a.pong:
        node = rclpy.create_node("round_trip_pong", start_parameter_services=False)
        pub = node.create_publisher(Float64MultiArray, "round_trip/pong", RELIABLE)
        node.create_subscription(Float64MultiArray, "round_trip/ping", pub.publish, STATE_SUB)
        executor = make_executor(a.executor, node.context)
        executor.add_node(node)
        try:
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        rclpy.try_shutdown()
        return 0
    echo = subprocess.Popen([sys.executable, __file__, "--pong", "--executor", a.executor], stdin=subprocess.DEVNULL)
    node = rclpy.create_node("round_trip_ping", start_parameter_services=False)
    pub = node.create_publisher(Float64MultiArray, "round_trip/ping", RELIABLE)
    sent, rtt, count = {}, [], [0]

    def on_pong(msg):
        t = sent.pop(int(msg.data[0]), None)
        if t is not None:
            rtt.append(time.perf_counter() - t)

    def ping():
        m = Float64MultiArray()
        m.data = [float(count[0])] + [0.0] * 6
        sent[count[0]] = time.perf_counter()
        pub.publish(m)
        count[0] += 1
    node.create_subscription(Float64MultiArray, "round_trip/pong", on_pong, STATE_SUB)
    executor = make_executor(a.executor, node.context)
    executor.add_node(node)
    try:
        t_match = time.monotonic() + 30.0        # until the echo is matched both ways
        while (pub.get_subscription_count() == 0 or node.count_publishers("round_trip/pong") == 0) \
                and time.monotonic() < t_match:
            executor.spin_once(timeout_sec=0.05)
        node.create_timer(1.0 / a.rate_hz, ping)
        t_end = time.monotonic() + a.seconds
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.1)
    finally:
        echo.send_signal(signal.SIGINT)
        echo.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown()
    warm = int(0.05 * len(rtt))          # the first 5 %: discovery settling
    r = np.asarray(rtt[warm:]) * 1e6
    out = {"executor": a.executor, "rate_hz": a.rate_hz, "pings": count[0], "answered": len(rtt)}
    if r.size:
        out.update({"round_trip_us": {"p50": float(np.median(r)), "p90": float(np.percentile(r, 90)),
                                      "p99": float(np.percentile(r, 99)), "max": float(r.max())},
                    "over_800_us_fraction": float(np.mean(r > 800.0)), "over_1_ms_fraction": float(np.mean(r > 1000.0))})
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
