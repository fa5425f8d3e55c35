"""Where the package's YAML lives, and the scenarios it holds. Light on purpose: bringup reads it
before it starts any node."""
from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

SCENARIOS = ["free_motion", "collision_unconstrained", "nearby_constrained",
             "collision_constrained", "stop_before_obstacle"]
HUMAN_SCENARIOS = ["human_reaches_in"]
CONTACT_SCENARIOS = ["unseen_hand", "clamp"]   # issue 18: contact_experiment


def config_dir() -> Path:
    """The install space's share/energy_safety_controller/config (colcon), else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
        d = Path(get_package_share_directory("energy_safety_controller")) / "config"
        if d.exists():
            return d
    except Exception:  # noqa: BLE001 - source tree
        pass
    return PACKAGE_DIR.parent / "config"
