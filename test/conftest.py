import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# Every test process gets its own DDS domain and localhost-only discovery (no cross-talk).
os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("PYTHONUNBUFFERED", "1")
sys.path.insert(0, str(ROOT))
URDF = ROOT / "urdf" / "kuka_lwr4.urdf"


@pytest.fixture(scope="session")
def robot():
    from energy_safety_controller.dynamics import RobotModel
    return RobotModel(URDF)


@pytest.fixture
def rng():
    return np.random.default_rng(int(os.environ.get("TEST_SEED", "20151001")))
