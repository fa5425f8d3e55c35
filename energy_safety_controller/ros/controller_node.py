"""controller_node: joint_states + obstacles → energy-safe torque QP → effort commands."""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from ..controller import SafetyController
from ..failsafe import StatusWindow
from ..params import CONTROLLER, answer_label, hold_label, runtime_change_refused
from .ros_common import (OBSTACLE_SUB, RELIABLE, STATE_SUB, JointOrder, SchemaParameters, create_output,
                         keypoint_array, pose_target, sample_stamp, spin_node, stamp_to_s)
from .telemetry_messages import controller_diagnostic, energy_message, external_torque_message, solver_message

RESTART_BACKSTEP_S = 0.5  # joint_states stamps this far back: the sim restarted (not reordering)


class ControllerNode(Node):
    def __init__(self):
        super().__init__("controller_node")
        self.params = SchemaParameters(self, CONTROLLER, self._on_config, runtime_change_refused)
        cfg = self.startup = self.params.config
        self.core = SafetyController(cfg)
        self.base_frame = cfg["base_frame"]
        self.joints = JointOrder(cfg["joint_names"])
        self.last_stamp = -math.inf
        self.last_tel = None
        self.status = StatusWindow()
        self.rejected_states, self.last_rejection, self._reported_rejections = 0, "", 0
        self.obstacle_rejections = 0
        self.restarts = 0
        self.last_state_wall = None
        self.cmd_pub = create_output(self, Float64MultiArray, "effort_controller/commands", RELIABLE)
        self.energy_pub = create_output(self, Float64MultiArray, "~/energy", RELIABLE)
        self.solver_pub = create_output(self, Float64MultiArray, "~/solver", RELIABLE)
        self.diag_pub = create_output(self, DiagnosticArray, "/diagnostics", 10)
        self.marker_pub = create_output(self, MarkerArray, "~/markers", 10)
        self.external_torque_pub = create_output(self, JointState, "~/external_torque", RELIABLE)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_SUB)
        for name, topic in zip(cfg["obstacles.names"], cfg["obstacles.topics"]):
            self.create_subscription(PointStamped, topic,
                                     lambda msg, n=name: self._on_obstacle(n, msg), OBSTACLE_SUB)
        if cfg["human.keypoint_count"]:
            self.create_subscription(PoseArray, cfg["human.topic"], self._on_keypoints, OBSTACLE_SUB)
        self.create_subscription(PoseStamped, "~/target_pose", self._on_target, 10)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=wall)
        self.create_timer(0.1, self._publish_markers, clock=wall)
        self.obstacle_sources = {}
        self.create_timer(0.5, self._check_obstacle_sources, clock=wall)
        self.get_logger().info(f"controller_node ready: {len(self.core.obstacles)} obstacle(s), "
                               f"safety {'on' if cfg['safety.enabled'] else 'off'}")

    def _on_config(self, cfg):
        self.core.request_config(cfg)  # applied atomically at the start of the next tick

    def _sample_stamp(self, what: str, header):
        """The sample's stamp [s], or None (logged) if its frame or stamp cannot be taken."""
        now = self.last_stamp if math.isfinite(self.last_stamp) else self.get_clock().now().nanoseconds * 1e-9
        stamp, why = sample_stamp(what, header, self.base_frame, now,
                                  self.params.config["obstacles.max_stamp_offset_s"])
        if why is not None:
            self.obstacle_rejections += header.frame_id == self.base_frame
            self.get_logger().error(why, throttle_duration_sec=2.0)
        return stamp

    def _on_obstacle(self, name, msg: PointStamped):
        stamp = self._sample_stamp(f"obstacle '{name}'", msg.header)
        if stamp is None:
            return
        why = self.core.set_obstacle(name, [msg.point.x, msg.point.y, msg.point.z], stamp)
        if why is not None:
            self.get_logger().warn(f"{why} (fail-safe: last valid sample kept)", throttle_duration_sec=2.0)

    def _on_keypoints(self, msg: PoseArray):
        """A person's keypoints (positions only); a NaN keypoint is occluded: that keypoint is not
        updated and goes stale after obstacles.timeout_s (conservative mode), the rest are taken."""
        stamp = self._sample_stamp(f"person '{self.params.config['human.name']}'", msg.header)
        if stamp is None:
            return
        for why in self.core.set_keypoints(keypoint_array(msg), stamp):
            self.get_logger().warn(f"{why} (fail-safe: last valid sample kept)", throttle_duration_sec=2.0)

    def _on_target(self, msg: PoseStamped):
        p, R, why = pose_target(msg, self.base_frame)
        why = why or self.core.set_target_pose(p, R)
        if why is not None:
            self.get_logger().error(f"{why}; ignored (the last valid target kept)", throttle_duration_sec=2.0)

    def _on_joint_state(self, msg: JointState):
        t = stamp_to_s(msg.header.stamp)
        if t <= self.last_stamp:
            if t < self.last_stamp - RESTART_BACKSTEP_S:
                self._restart(t)            # the sim restarted: stamps begin again
            else:
                return  # a repeated state (the sim re-announces until the first command): answered once
        self.last_stamp = t
        self.last_state_wall = time.monotonic()
        t0 = time.perf_counter()
        try:
            q = self.joints.pick(msg.name, msg.position)
            qd = self.joints.pick(msg.name, msg.velocity)
            effort = self.joints.pick(msg.name, msg.effort) if len(msg.effort) == len(msg.name) else None
            tau, tel = self.core.compute(t, q, qd, effort)
        except (KeyError, IndexError, ValueError) as e:
            # fail-safe: no command for this state, so the sim's watchdog brakes
            self.rejected_states += 1
            self.last_rejection = f"joint_states at t = {t:.3f} s rejected: {e}"
            self.get_logger().error(self.last_rejection, throttle_duration_sec=2.0)
            return
        tick_us = (time.perf_counter() - t0) * 1e6
        cmd = Float64MultiArray()
        cmd.layout.dim = [MultiArrayDimension(label=answer_label(msg.header.stamp),
                                              size=len(tau), stride=len(tau))]
        cmd.data = tau.tolist()
        if self.core.config["command.hold_check"]:   # (7 × 1): whether a real-time sim may hold it
            steps = int(self.core.holds_into_next_state(t, q, qd, tau))
            cmd.layout.dim.append(MultiArrayDimension(label=hold_label(steps), size=1, stride=1))
        self.cmd_pub.publish(cmd)
        self.status.add(tel)
        self.last_tel = tel
        # per-tick telemetry is built and sent only while someone subscribes (a recorder, a plot)
        if self.energy_pub.get_subscription_count() > 0:
            self.energy_pub.publish(energy_message(tel, t))
        if self.solver_pub.get_subscription_count() > 0:
            self.solver_pub.publish(solver_message(tel, t, tick_us))
        if tel.contact is not None and self.external_torque_pub.get_subscription_count() > 0:
            self.external_torque_pub.publish(external_torque_message(tel, t, self.core.robot.joint_names))

    def _check_obstacle_sources(self):
        cfg = self.params.config
        for name, topic in zip(cfg["obstacles.names"], cfg["obstacles.topics"]):
            n = self.count_publishers(topic)
            if n > 1 and self.obstacle_sources.get(name, 0) <= 1:
                self.get_logger().warn(f"obstacle '{name}': {n} publishers on '{topic}'; their samples "
                                       "are interleaved (jumps become re-acquisitions, never solved)")
            self.obstacle_sources[name] = n

    def _restart(self, t):
        """Stamps jumped back: a new plant. Fresh tracks, trajectory and stamp bookkeeping."""
        self.restarts += 1
        self.get_logger().warn(f"joint_states stamps went back from {self.last_stamp:.3f} s to {t:.3f} s: "
                               "the sim restarted; tracks, trajectory and stamps reset")
        self.core = SafetyController(self.params.config)
        self.last_stamp = -math.inf

    def _publish_diagnostics(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = controller_diagnostic("energy_safety_controller: controller", self.status, self.last_tel,
                                   self.startup, self.params.config, {ob.name: ob.counts for ob in self.core.obstacles})
        if self.rejected_states > self._reported_rejections:
            st.level = DiagnosticStatus.ERROR
            st.message = (f"{self.rejected_states - self._reported_rejections} joint_states rejected "
                          f"(no command sent; the sim's watchdog brakes): {self.last_rejection}")
            self._reported_rejections = self.rejected_states
        crowded = {k: v for k, v in self.obstacle_sources.items() if v > 1}
        if crowded:
            text = ", ".join(f"'{k}' has {v} publishers" for k, v in crowded.items())
            st.values.append(KeyValue(key="obstacle topics with several publishers", value=text))
            if st.level == DiagnosticStatus.OK:
                st.level = DiagnosticStatus.WARN
            st.message = f"{text}: samples interleaved; {st.message}"
        if self.restarts:
            st.values.append(KeyValue(key="sim restarts detected", value=str(self.restarts)))
        if self.obstacle_rejections:
            st.values.append(KeyValue(key="obstacle samples off the clock", value=str(self.obstacle_rejections)))
            if st.level == DiagnosticStatus.OK:
                st.level, st.message = DiagnosticStatus.WARN, (f"{self.obstacle_rejections} obstacle samples "
                                                               "rejected: stamps off the controller clock")
        arr.status = [st]
        self.diag_pub.publish(arr)

    def _publish_markers(self):
        cfg = self.core.config or self.params.config
        arr = MarkerArray()
        mid = 0
        for ob in self.core.obstacles:
            if ob.position is None:
                continue
            for radius, rgba, ns in ((ob.radius_m, (0.9, 0.2, 0.2, 0.8), "obstacle"),
                                     (ob.radius_m + cfg["safety.d_safe_m"], (0.9, 0.6, 0.1, 0.15), "d_safe"),
                                     (ob.radius_m + cfg["safety.d_max_m"], (0.2, 0.7, 0.2, 0.08), "d_max")):
                m = Marker()
                m.header.frame_id = self.base_frame
                m.header.stamp = self.get_clock().now().to_msg()
                m.ns, m.id, m.type, m.action = f"{ob.name}/{ns}", mid, Marker.SPHERE, Marker.ADD
                m.pose.position.x, m.pose.position.y, m.pose.position.z = map(float, ob.position)
                m.pose.orientation.w = 1.0
                m.scale.x = m.scale.y = m.scale.z = 2.0 * radius
                m.color.r, m.color.g, m.color.b, m.color.a = rgba
                arr.markers.append(m)
                mid += 1
        self.marker_pub.publish(arr)


def main(args=None) -> int:
    return spin_node(ControllerNode, args, schema_node=CONTROLLER, doc=__doc__)


if __name__ == "__main__":
    import sys
    sys.exit(main())
