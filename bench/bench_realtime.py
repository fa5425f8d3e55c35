"""Real-time mode over DDS: how sim time follows the wall clock, and how many steps were
commanded, held or braked, at several control periods, each with and without a CPU hog on one
core. Measured side by side in one run; prints figures only (never a pass/fail).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))
os.environ.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 30))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ros_helpers import CONFIG, Listener, node_process, spin_until, stop  # noqa: E402


def measure(period: float, hog: bool, seconds: float, log_dir: Path) -> dict:
    node = Listener({"/joint_states": JointState})
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append(m.status[0]) if m.status[0].name.endswith(": sim") else None, 10)
    files = [CONFIG / "defaults.yaml", CONFIG / "free_motion.yaml"]
    per = [f"control_period_s:={period}"]
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
    sim = node_process("sim_node", files, ["sim.mode:=realtime", *per], log_dir)
    ctrl = node_process("controller_node", files, ["use_sim_time:=true", *per], log_dir)
    try:
        js = node.msgs["/joint_states"]
        spin_until(node, lambda: len(js) > 10, 60.0)
        s0 = js[-1].header.stamp
        w0 = time.monotonic()
        spin_until(node, lambda: time.monotonic() - w0 > seconds, seconds + 5)
        s1 = js[-1].header.stamp
        rate = ((s1.sec - s0.sec) + (s1.nanosec - s0.nanosec) * 1e-9) / (time.monotonic() - w0)
        spin_until(node, lambda: False, 1.2)
        counts = {kv.key: int(kv.value) for kv in diags[-1].values} if diags else {}
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
        stop(ctrl, sim)
        node.destroy_node()
    return {"period_s": period, "hog": hog, "sim_per_wall": rate, **counts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0, help="wall-clock seconds per case")
    ap.add_argument("--periods", type=float, nargs="+", default=[0.004, 0.002, 0.001], help="control periods [s]")
    a = ap.parse_args(argv)
    rclpy.init()
    log_dir = Path("/tmp") / f"bench_realtime_{os.getpid()}"
    log_dir.mkdir(exist_ok=True)
    rows = []
    try:
        for period in a.periods:
            for hog in (False, True):
                print(f"[bench_realtime] {period * 1e3:.0f} ms, hog={hog} ...", file=sys.stderr, flush=True)
                rows.append(measure(period, hog, a.seconds, log_dir))
    finally:
        rclpy.try_shutdown()
    print(f"\n{'period':>8} {'hog':>5} {'sim/wall':>9} {'steps':>7} {'commanded':>10} {'held':>7} {'braked':>7}")
    for r in rows:
        n = max(r.get("steps", 0), 1)
        print(f"{r['period_s'] * 1e3:6.0f}ms {str(r['hog']):>5} {r['sim_per_wall']:9.3f} {r.get('steps', 0):7d} "
              f"{r.get('steps_commanded', 0) / n:10.1%} {r.get('steps_held', 0) / n:7.1%} {r.get('steps_braked', 0) / n:7.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
