"""Where the package's files live (its YAML, its URDF), and the scenarios it holds. Light on purpose:
bringup reads it before it starts any node, sim_node before it builds its plant."""
from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

SCENARIOS = ["free_motion", "collision_unconstrained", "nearby_constrained",
             "collision_constrained", "stop_before_obstacle"]
HUMAN_SCENARIOS = ["human_reaches_in"]
CONTACT_SCENARIOS = ["unseen_hand", "clamp"]   # issue 18: contact_experiment


def config_dir() -> Path:
    """The scenarios' YAML: the install space's share/energy_safety_controller/config (colcon), else the source tree's."""
    return package_file("config")


def package_file(*parts: str) -> Path:
    """A file of the package: installed share/ (ament) first, else the source tree."""
    candidates = [PACKAGE_DIR.parent.joinpath(*parts)]
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
        candidates.insert(0, Path(get_package_share_directory("energy_safety_controller")).joinpath(*parts))
    except Exception:  # noqa: BLE001 - not installed through ament, use the source tree
        pass
    for c in candidates:
        if c.exists():
            return c
    raise FileNotFoundError(f"{parts[-1]} not found in {[str(c) for c in candidates]}")


def default_urdf() -> Path:
    """The package's LWR4 URDF: installed share/ or the source tree."""
    return package_file("urdf", "kuka_lwr4.urdf")


def urdf_path(config) -> Path:
    """A configuration's robot_description_path, else the package's LWR4 URDF."""
    return Path(config["robot_description_path"]) if config["robot_description_path"] else default_urdf()
