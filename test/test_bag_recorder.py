"""bag_recorder: every message of a burst in the bag, in order (a callback takes what its topic queued)."""
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

from ros_helpers import ROOT, isolated_domain

_DOMAINS = iter(range(1000))


@pytest.fixture
def ros():
    yield from isolated_domain(53, _DOMAINS)


def test_bursts_faster_than_the_recorder_wakes_are_recorded_whole_and_in_order(ros, tmp_path):
    """20 bursts of 300 messages, each published at once (reliable, KEEP_ALL: none dropped by the
    publisher): all 6000 in the bag, in publication order, though the recorder wakes every 2 ms."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    bag = tmp_path / "burst"
    rec = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.ros.bag_recorder", "--output", str(bag),
                            "--topics", "/burst"], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node("burst_publisher")
    try:
        pub = node.create_publisher(Int64, "/burst", QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL,
                                                                 reliability=ReliabilityPolicy.RELIABLE))
        t0 = time.monotonic()
        while pub.get_subscription_count() == 0:
            assert time.monotonic() - t0 < 60 and rec.poll() is None, "the recorder never subscribed"
            time.sleep(0.05)
        time.sleep(0.5)            # its discovery poll has made the connection
        for b in range(20):
            for k in range(300):
                pub.publish(Int64(data=300 * b + k))
            time.sleep(0.05)
        time.sleep(1.0)
    finally:
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=30)
        node.destroy_node()
    assert rec.returncode == 0, out
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        got = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert got == list(range(6000)), (len(got), out[-500:])
