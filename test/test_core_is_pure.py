"""The core is usable from plain Python: importing it never pulls in rclpy."""
import subprocess
import sys

from ros_helpers import ROOT

CORE = ["dynamics", "safety", "qp", "trajectory", "controller", "plant", "params", "simulation",
        "metrics", "experiments", "plotting", "obstacle_motion"]


def test_core_modules_import_without_rclpy():
    code = ("import sys\n" + "".join(f"import energy_safety_controller.{m}\n" for m in CORE)
            + "print('rclpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
