"""sim_node: the PyBullet LWR4 plant as a ROS node (lockstep or real-time), with a watchdog brake.

Lockstep handshake: the sim publishes state k (joint_states stamped t_k = k·δt, and /clock) and
does not step until a command arrives; the first command received after state k is applied for
step k, then state k+1 is published. Until the first command it re-announces state 0 every
0.2 s (the controller answers a given stamp once). Without a fresh command for
sim.command_timeout_s (wall clock) the sim brakes — gravity compensation plus joint damping, never
zero torque — and steps in real time, so that sim time does not freeze with a dead controller.
"""
from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from .failsafe import brake_torque
from .params import CONTROLLER, SIM, Config
from .ros_common import OBSTACLE_SUB, RELIABLE, SchemaParameters, s_to_stamp, spin_node
from .simulation import make_plant


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        self.params = SchemaParameters(self, SIM, self._on_config)
        cfg = self.cfg = self.params.config
        self.plant = make_plant(cfg, Config(CONTROLLER))
        self.n = len(self.plant.joints)
        self.mode = cfg["sim.mode"]
        self.state = self.plant.state()
        self.command = None            # last command (zero-order hold in real-time mode)
        self.held_steps = 0            # steps the current command has been applied for
        self.waiting = True            # lockstep: state published, command pending
        self.first_command = False
        self.braking = False
        self.last_cmd_wall = time.monotonic()
        self.brake_start = None        # (wall time, step) when the lockstep brake began
        self.rt_start = None           # (wall time, step) of the real-time clock
        self.js_pub = self.create_publisher(JointState, "joint_states", RELIABLE)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", RELIABLE)
        self.contact_pub = self.create_publisher(Float64MultiArray, "~/contact_forces", RELIABLE)
        self.bodies_pub = self.create_publisher(PoseArray, "~/obstacles", 10)
        self.status_pub = self.create_publisher(String, "~/status", 10)
        self.create_subscription(Float64MultiArray, "effort_controller/commands", self._on_command, RELIABLE)
        for name, topic in zip(cfg["obstacles.names"], cfg["obstacles.topics"]):
            self.create_subscription(PointStamped, topic,
                                     lambda msg, n=name: self._on_obstacle(n, msg), OBSTACLE_SUB)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._announce, clock=wall)
        self.create_timer(0.01, self._watchdog, clock=wall)
        self.create_timer(0.1, self._publish_bodies, clock=wall)
        if self.mode == "realtime":
            self.create_timer(cfg["control_period_s"], self._realtime_tick, clock=wall)
        self._publish_state()
        self.get_logger().info(f"sim_node ready ({self.mode}, dt = {self.plant.dt} s)")

    def _on_config(self, cfg):
        self.cfg = cfg

    def _on_obstacle(self, name, msg):
        if msg.header.frame_id != self.cfg["base_frame"]:
            self.get_logger().error(f"obstacle '{name}' in frame '{msg.header.frame_id}' ignored; "
                                    f"expected '{self.cfg['base_frame']}'", throttle_duration_sec=2.0)
            return
        try:
            self.plant.move_obstacle(name, [msg.point.x, msg.point.y, msg.point.z])
        except ValueError as e:   # NaN/inf: the body stays where it was
            self.get_logger().error(f"{e}; body kept at its last valid position", throttle_duration_sec=2.0)

    def _on_command(self, msg):
        tau = np.asarray(msg.data, float)
        if tau.shape != (self.n,) or not np.all(np.isfinite(tau)):
            self.get_logger().error(f"command needs {self.n} finite efforts, got {list(msg.data)}",
                                    throttle_duration_sec=1.0)
            return
        self.command = tau
        self.held_steps = 0
        self.last_cmd_wall = time.monotonic()
        self.first_command = True
        if self.braking:
            self.braking = False
            self._status("command stream back; brake released")
        if self.mode == "lockstep" and self.waiting:
            self._step(tau)

    def _brake_torque(self, s):
        b = self.plant.inverse_dynamics(s.q, s.qd, np.zeros(self.n))  # gravity + Coriolis, plant model
        return brake_torque(self.plant.mass_matrix(s.q), b, s.qd, self.cfg["brake.gain_1_s"],
                            self.plant.torque_limit)

    def _step(self, tau):
        self.state = self.plant.step(tau)
        self._publish_state()

    def _watchdog(self):
        now = time.monotonic()
        if not self.first_command and self.mode == "lockstep":
            return  # nothing to guard yet: the arm has not moved
        if now - self.last_cmd_wall <= self.cfg["sim.command_timeout_s"]:
            return
        if not self.braking:
            self.braking = True
            self.brake_start = (now, self.plant.steps)
            self._status(f"no command for {now - self.last_cmd_wall:.2f} s: braking "
                         "(gravity compensation + joint damping)", error=True)
        if self.mode == "lockstep":  # step in real time under the brake
            self._step_due(self.brake_start, now)

    def _step_due(self, start, now):
        """Step as many times as wall time since `start` asks (at most 100 per call), publish once."""
        w0, k0 = start
        due = min(k0 + int((now - w0) / self.plant.dt) - self.plant.steps, 100)
        for _ in range(max(0, due)):
            brake = self.braking or self.command is None
            self.state = self.plant.step(self._brake_torque(self.state) if brake else self.command)
            self.held_steps += not brake
        if due > 0:
            if self.mode == "realtime" and self.held_steps > 1:
                self.get_logger().warn(f"real time: a command was held for {self.held_steps} steps of "
                                       f"{self.plant.dt * 1e3:.1f} ms; raise control_period_s if this persists",
                                       throttle_duration_sec=5.0)
            self._publish_state()

    def _realtime_tick(self):
        now = time.monotonic()
        if self.rt_start is None:
            self.rt_start = (now, self.plant.steps)
        self._step_due(self.rt_start, now)

    def _announce(self):
        if self.mode == "lockstep" and not self.first_command:
            self._publish_state()

    def _publish_state(self):
        s = self.state
        js = JointState()
        s_to_stamp(s.t_s, js.header.stamp)
        js.name = self.plant.joint_names
        js.position, js.velocity, js.effort = s.q.tolist(), s.qd.tolist(), s.tau_applied.tolist()
        clk = ClockMsg()
        s_to_stamp(s.t_s, clk.clock)
        self.clock_pub.publish(clk)
        self.waiting = True
        self.js_pub.publish(js)
        if self.cfg["sim.publish_contacts"]:
            m = Float64MultiArray()
            m.layout.dim = [MultiArrayDimension(label=",".join(self.plant.obstacles), size=len(s.contact_force_N),
                                                stride=len(s.contact_force_N))]
            m.data = s.contact_force_N.tolist()
            self.contact_pub.publish(m)

    def _publish_bodies(self):
        pa = PoseArray()
        pa.header.frame_id = self.cfg["base_frame"]
        s_to_stamp(self.state.t_s, pa.header.stamp)
        for name in self.plant.obstacles:
            p = self.plant.obstacle_position(name)
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = map(float, p)
            pose.orientation.w = 1.0
            pa.poses.append(pose)
        self.bodies_pub.publish(pa)

    def _status(self, text, error=False):
        # one call site per severity: rclpy refuses a call site that logs at two severities
        if error:
            self.get_logger().error(text)
        else:
            self.get_logger().info(text)
        self.status_pub.publish(String(data=text))


def main(args=None):
    spin_node(SimNode, args, cleanup=lambda node: node.plant.close())


if __name__ == "__main__":
    main()
