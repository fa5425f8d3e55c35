"""The transport floor: a controller node that does no work.

It answers every joint_states with a command labelled with the state's stamp, like
controller_node, but the torque is the state's own reported effort (zero at first): no model,
no QP, no telemetry, no parameter services. With sim_node on the other side, what it reaches is
what the DDS round trip, the rclpy executor and the sim's step leave for a controller on this
machine (make bench, (g)). Bench-only; never drives a robot.
"""
from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from energy_safety_controller.params import answer_label
from energy_safety_controller.ros.ros_common import RELIABLE, STATE_SUB


def main(argv=None) -> int:
    argparse.ArgumentParser(prog="null_controller", description=__doc__.splitlines()[0]).parse_args(argv)
    rclpy.init()
    node = rclpy.create_node("controller_node", parameter_overrides=[],
                             start_parameter_services=False)
    pub = node.create_publisher(Float64MultiArray, "effort_controller/commands", RELIABLE)

    def on_state(msg: JointState):
        cmd = Float64MultiArray()
        cmd.layout.dim = [MultiArrayDimension(
            label=answer_label(msg.header.stamp),
            size=len(msg.name), stride=len(msg.name))]
        cmd.data = list(msg.effort) if len(msg.effort) == len(msg.name) else [0.0] * len(msg.name)
        pub.publish(cmd)
    node.create_subscription(JointState, "joint_states", on_state, STATE_SUB)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
