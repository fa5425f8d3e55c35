"""obstacle_node: a stand-in for a tracked person or object, publishing geometry_msgs/PointStamped."""
from __future__ import annotations

from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from ..obstacle_motion import obstacle_position
from ..params import OBSTACLE
from .ros_common import LATCHED, SchemaParameters, create_output, spin_node


class ObstacleNode(Node):
    def __init__(self):
        super().__init__("obstacle_node")
        self.params = SchemaParameters(self, OBSTACLE)
        cfg = self.params.config
        self.pub = create_output(self, PointStamped, cfg["topic"], LATCHED)
        self.t0 = None
        self.create_timer(1.0 / cfg["rate_hz"], self._tick)  # node clock: sim time with use_sim_time
        self.get_logger().info(f"obstacle_node: {cfg['motion']} on '{cfg['topic']}' at {cfg['rate_hz']} Hz")

    def _tick(self):
        cfg = self.params.config
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        if t == 0.0 and self.get_parameter("use_sim_time").value:
            return            # no /clock yet: the motion starts on the first sim time, not before
        if self.t0 is None:
            self.t0 = t
        p = obstacle_position(cfg, t - self.t0)
        msg = PointStamped()
        msg.header.stamp = now.to_msg()
        msg.header.frame_id = cfg["frame_id"]
        msg.point.x, msg.point.y, msg.point.z = map(float, p)
        self.pub.publish(msg)


def main(args=None) -> int:
    return spin_node(ObstacleNode, args, schema_node=OBSTACLE, doc=__doc__)


if __name__ == "__main__":
    import sys
    sys.exit(main())
