"""human_node: a scripted person (walks in, reaches into the workspace, leaves) as geometry_msgs/PoseArray keypoints."""
from __future__ import annotations

from geometry_msgs.msg import Pose, PoseArray
from rclpy.node import Node

from ..human_motion import KEYPOINTS, ScriptedPerson
from ..params import HUMAN
from .ros_common import LATCHED, SchemaParameters, create_output, spin_node


class HumanNode(Node):
    def __init__(self):
        super().__init__("human_node")
        self.params = SchemaParameters(self, HUMAN)
        cfg = self.params.config
        if cfg["human.keypoint_count"] != len(KEYPOINTS):
            raise ValueError(f"human.keypoint_count is {cfg['human.keypoint_count']}; the scripted person "
                             f"has {len(KEYPOINTS)} keypoints ({', '.join(KEYPOINTS)})")
        self.person = ScriptedPerson(cfg)
        self.pub = create_output(self, PoseArray, cfg["human.topic"], LATCHED)
        self.t0 = None
        self.create_timer(1.0 / cfg["keypoint_rate_hz"], self._tick)  # sim time with use_sim_time
        self.get_logger().info(f"human_node: '{cfg['human.name']}' on '{cfg['human.topic']}' at "
                               f"{cfg['keypoint_rate_hz']} Hz, in the workspace from t = "
                               f"{self.person.t_arrive:.1f} s to {self.person.t_lowered:.1f} s")

    def _tick(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        if t == 0.0 and self.get_parameter("use_sim_time").value:
            return            # no /clock yet: the script starts on the first sim time
        if self.t0 is None:
            self.t0 = t
        msg = PoseArray()
        msg.header.stamp = now.to_msg()
        msg.header.frame_id = self.params.config["frame_id"]
        for p in self.person.keypoints(t - self.t0):
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = map(float, p)
            pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.pub.publish(msg)


def main(args=None) -> int:
    return spin_node(HumanNode, args, schema_node=HUMAN, doc=__doc__)


if __name__ == "__main__":
    import sys
    sys.exit(main())
