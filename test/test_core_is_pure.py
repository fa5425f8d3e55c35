"""The core is usable from plain Python: only energy_safety_controller/ros/ may import rclpy."""
import ast
import subprocess
import sys

from ros_helpers import ROOT

PKG = ROOT / "energy_safety_controller"
CORE = sorted(p for p in PKG.glob("*.py") if p.name != "__init__.py")


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            yield ("." * node.level) + (node.module or "")


def test_no_core_module_imports_rclpy_or_the_ros_subpackage():
    assert len(CORE) >= 15
    for path in CORE:
        for name in _imports(path):
            assert not name.startswith(("rclpy", "rosidl", ".ros", "energy_safety_controller.ros")), \
                f"{path.name} imports {name}"


def test_every_rclpy_user_lives_in_the_ros_subpackage():
    users = {p.name for p in PKG.rglob("*.py") if any(n.startswith("rclpy") for n in _imports(p))}
    ros = {p.name for p in (PKG / "ros").glob("*.py")}
    assert users and users <= ros, users - ros


def test_core_modules_import_without_rclpy():
    code = ("import sys\n" + "".join(f"import energy_safety_controller.{p.stem}\n" for p in CORE)
            + "print('rclpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
