import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# Every test process gets its own DDS domains and localhost-only discovery (no cross-talk): an
# xdist worker w owns domains 1 + 110·w … 110 + 110·w (the first for its own DDS tests, the rest
# for ros_helpers.isolated_domain), so that two workers never share one.
DOMAINS_PER_WORKER = 110
WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0)
os.environ["ROS_DOMAIN_ID"] = str(1 + DOMAINS_PER_WORKER * WORKER)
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
