"""sim_node: the PyBullet LWR4 plant as a ROS node (lockstep or real-time), with a watchdog brake.

Lockstep handshake: the sim publishes state k (joint_states stamped t_k = k·δt) and
does not step until the command for state k arrives (the controller labels its command's layout
with the stamp it answers); it is applied for step k, then state k+1 is published. Commands for
another state, and second commands, are dropped and counted. With more than one publisher on
the command topic, unlabelled commands are refused (nobody can tell whose they are) and
/diagnostics reports ERROR; labelled ones still pair one per state, the first for a state wins. A controller that comes back while the sim brakes (stalled,
restarted) first answers old states: the sim then holds still (sim.command_timeout_s at most)
and re-offers its newest state, so that the handover happens in one round trip. Until the first command it re-announces state 0 every
0.2 s (the controller answers a given stamp once). Without a fresh command for
sim.command_timeout_s (wall clock) the sim brakes — gravity compensation plus joint damping, never
zero torque — and steps in real time, so that sim time does not freeze with a dead controller.
/clock goes out at sim.clock_rate_hz of sim time, not with every state (in lockstep too): every
use_sim_time node wakes for each one, and the tick needs none (its time is the state's stamp). /diagnostics also reports the command latency (state k published → command for k received,
wall clock) as p50/p99/max over the run.
"""
from __future__ import annotations

import collections
import functools
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from ..failsafe import brake_torque, holds
from ..params import CONTROLLER, SIM, Config, holdable_steps
from .ros_common import (OBSTACLE_SUB, RELIABLE, SchemaParameters, answered_step, create_output, s_to_stamp,
                         spin_node)

LATENCY_WINDOW = 4096      # states remembered for pairing a command with its state's publish time
LATENCY_SAMPLES = 200_000  # command latencies kept for the /diagnostics percentiles


@functools.cache
def import_joint_limit_check():
    """control_loop.keeps_joint_limits, which brings the QP module's imports (SciPy, OSQP, the
    kernels: about a second): real time holds late commands and imports it at start; lockstep steps
    on a command or under the brake, never holds, and so does not pay it. Cached: a held step
    takes it from here, not from an import statement."""
    from ..control_loop import keeps_joint_limits  # noqa: PLC0415
    return keeps_joint_limits


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        self.params = SchemaParameters(self, SIM, self._on_config)
        cfg = self.cfg = self.params.config
        from ..plant import make_plant  # noqa: PLC0415 - pybullet prints a banner on import
        self.plant = make_plant(cfg, Config(CONTROLLER))
        self.n = len(self.plant.joints)
        self.mode = cfg["sim.mode"]
        self.state = self.plant.state()
        self.command = None            # last command (zero-order hold in real-time mode)
        self.command_step = 0          # the state (step index) the current command answers
        self.command_hold = None       # steps it may be held after its own, as its label says (None: unsaid)
        self.waiting = True            # lockstep: state published, command pending
        self.first_command = False
        self.braking = False
        self.last_cmd_wall = time.monotonic()
        self.brake_start = None        # (wall time, step) when the lockstep brake began
        self.rt_start = None           # (wall time, step) of the real-time clock
        self._next_clock_s = -float("inf")   # /clock at sim.clock_rate_hz
        self.command_sources = 1       # publishers on the command topic (graph query at 10 Hz)
        self.resync_until = 0.0        # lockstep brake: hold still until then for a returning controller
        self.counts = {"steps": 0, "steps_commanded": 0, "steps_held": 0, "steps_braked": 0,
                       "commands_dropped": 0, "commands_refused": 0}
        # command latency: wall time from publishing state k to receiving the command for k
        self._published_wall = np.full(LATENCY_WINDOW, np.nan)
        self.latencies_s = collections.deque(maxlen=LATENCY_SAMPLES)
        self.js_pub = create_output(self, JointState, "joint_states", RELIABLE)
        self.clock_pub = create_output(self, ClockMsg, "/clock", RELIABLE)
        self.contact_pub = create_output(self, Float64MultiArray, "~/contact_forces", RELIABLE)
        self.bodies_pub = create_output(self, PoseArray, "~/obstacles", 10)
        self.status_pub = create_output(self, String, "~/status", 10)
        self.create_subscription(Float64MultiArray, "effort_controller/commands", self._on_command, RELIABLE)
        for name, topic in zip(cfg["obstacles.names"], cfg["obstacles.topics"]):
            self.create_subscription(PointStamped, topic,
                                     lambda msg, n=name: self._on_obstacle(n, msg), OBSTACLE_SUB)
        self.person_built = bool(cfg["human.initial_keypoints_m"]) or not cfg["human.keypoint_count"]
        if cfg["human.keypoint_count"]:
            self.create_subscription(PoseArray, cfg["human.topic"], self._on_keypoints, OBSTACLE_SUB)
            self.link_contact_pub = create_output(self, Float64MultiArray, "~/link_contacts", RELIABLE)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._announce, clock=wall)
        self.create_timer(0.01, self._watchdog, clock=wall)
        self.create_timer(0.1, self._publish_bodies, clock=wall)
        self.create_timer(0.1, self._check_command_sources, clock=wall)
        self.diag_pub = create_output(self, DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics, clock=wall)
        if self.mode == "realtime":
            import_joint_limit_check()   # now, not in the first held step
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

    def _on_keypoints(self, msg):
        """Move the person's capsules; the first complete frame sizes them (unless
        human.initial_keypoints_m did). A segment with an occluded (NaN) end stays where it was."""
        from ..plant import add_person, move_person  # noqa: PLC0415
        if msg.header.frame_id != self.cfg["base_frame"]:
            self.get_logger().error(f"keypoints in frame '{msg.header.frame_id}' ignored; expected "
                                    f"'{self.cfg['base_frame']}'", throttle_duration_sec=2.0)
            return
        kp = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], float).reshape(-1, 3)
        if len(kp) != self.cfg["human.keypoint_count"]:
            self.get_logger().error(f"{len(kp)} keypoints, expected {self.cfg['human.keypoint_count']}; "
                                    "frame ignored", throttle_duration_sec=2.0)
            return
        if not self.person_built:
            if not np.all(np.isfinite(kp)):
                return
            add_person(self.plant, self.cfg, kp)
            self.person_built = True
        move_person(self.plant, self.cfg, kp)

    def _on_command(self, msg):
        tau = np.asarray(msg.data, float)
        if tau.shape != (self.n,) or not np.all(np.isfinite(tau)):
            self.get_logger().error(f"command needs {self.n} finite efforts, got {list(msg.data)}",
                                    throttle_duration_sec=1.0)
            return
        answered = answered_step(msg, self.plant.dt)
        if answered is None:
            if self.command_sources > 1:   # whose command is this? nobody can tell: refused
                self.counts["commands_refused"] += 1
                return
            answered = self.plant.steps            # an unlabelled command answers the newest state
        if self.mode == "lockstep" and (not self.waiting or answered != self.plant.steps):
            self.counts["commands_dropped"] += 1   # one command per published state, for that state
            if self.braking:   # a controller is back but behind: hold still and offer it this state
                self.resync_until = time.monotonic() + self.cfg["sim.command_timeout_s"]
                self._publish_state()
            return
        self.resync_until = 0.0
        sent = self._published_wall[answered % LATENCY_WINDOW]
        if self.plant.steps - answered < LATENCY_WINDOW and sent == sent:   # not NaN
            self.latencies_s.append(time.perf_counter() - sent)
        self.command, self.command_step = tau, answered
        self.command_hold = holdable_steps(msg.layout.dim)   # None: the command does not say
        self.last_cmd_wall = time.monotonic()
        self.first_command = True
        if self.braking:
            self.braking = False
            self._status("command stream back; brake released")
        if self.mode == "lockstep":
            self.waiting = False
            self._step(tau)

    def _check_command_sources(self):
        n = self.count_publishers("effort_controller/commands")
        if n > 1 and self.command_sources <= 1:
            self._status(f"{n} publishers on effort_controller/commands: unlabelled commands refused, "
                         "one command per state", error=True)
        elif n <= 1 < self.command_sources:
            self._status("one command publisher again; unlabelled commands accepted")
        self.command_sources = n

    def _brake_torque(self, s):
        b = self.plant.inverse_dynamics(s.q, s.qd, np.zeros(self.n))  # gravity + Coriolis, plant model
        return brake_torque(self.plant.mass_matrix(s.q), b, s.qd, self.cfg["brake.gain_1_s"],
                            self.plant.torque_limit)

    def _step(self, tau, kind="steps_commanded"):
        self.state = self.plant.step(tau)
        self.counts["steps"] += 1
        self.counts[kind] += 1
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
        if self.mode == "lockstep" and now >= self.resync_until:  # step in real time under the brake
            self._step_due(self.brake_start, now)
        elif self.mode == "lockstep":   # resynchronising with a controller: the brake clock waits
            self.brake_start = (now, self.plant.steps)

    def _step_due(self, start, now):
        """Step as many times as wall time since `start` asks (at most 100 per call), publish once.

        Real time: a command is applied for at most sim.max_hold_steps steps (a late controller
        leaves it held), and held only while it keeps the joints within their one-step bounds
        (control_loop.keeps_joint_limits) and for no more steps than its label allows
        (controller_node's command.hold_check: the energy rows); then the brake until a fresh
        command arrives."""
        w0, k0 = start
        due = min(k0 + int((now - w0) / self.plant.dt) - self.plant.steps, 100)
        for _ in range(max(0, due)):
            age = self.plant.steps - self.command_step      # steps since the state it answers
            usable = (not self.braking and self.command is not None and self.command_sources <= 1
                      and holds(age, self.cfg["sim.max_hold_steps"], self.command_hold)
                      and (age == 0 or import_joint_limit_check()(self.plant, self.state, self.command,
                                                          self.cfg["limits.braking_acceleration_rad_s2"])))
            if usable:
                tau, kind = self.command, ("steps_held" if age else "steps_commanded")
            else:
                tau, kind = self._brake_torque(self.state), "steps_braked"
            self.state = self.plant.step(tau)
            self.counts["steps"] += 1
            self.counts[kind] += 1
        if due > 0:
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
        if s.t_s >= self._next_clock_s:
            clk = ClockMsg()
            s_to_stamp(s.t_s, clk.clock)
            self.clock_pub.publish(clk)
            self._next_clock_s = s.t_s + 1.0 / self.cfg["sim.clock_rate_hz"] - 0.5 * self.plant.dt
        self.waiting = True
        self._published_wall[self.plant.steps % LATENCY_WINDOW] = time.perf_counter()
        self.js_pub.publish(js)
        # contact telemetry: built and sent only while someone subscribes
        if not self.cfg["sim.publish_contacts"]:
            return
        bodies = list(self.plant.bodies())
        if self.contact_pub.get_subscription_count() > 0:
            m = Float64MultiArray()
            m.layout.dim = [MultiArrayDimension(label=",".join(bodies), size=len(bodies), stride=len(bodies))]
            m.data = s.contact_force_N.tolist()
            self.contact_pub.publish(m)
        if self.cfg["human.keypoint_count"] and self.link_contact_pub.get_subscription_count() > 0:
            # normal force per (body, robot link): rows bodies, columns links (base first)
            links = [self.plant.link_names[i] for i in sorted(self.plant.link_names)]
            lc = Float64MultiArray()
            lc.layout.dim = [MultiArrayDimension(label="bodies=" + ",".join(bodies), size=len(bodies),
                                                 stride=len(bodies) * len(links)),
                             MultiArrayDimension(label="links=" + ",".join(links), size=len(links),
                                                 stride=len(links))]
            lc.data = [float(x) for b in bodies
                       for x in self.plant.link_contacts.get(b, np.zeros(len(links)))]
            self.link_contact_pub.publish(lc)

    def _publish_diagnostics(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus(name="energy_safety_controller: sim", hardware_id="lwr4")
        c = self.counts
        if self.command_sources > 1:
            st.level, st.message = DiagnosticStatus.ERROR, (f"{self.command_sources} command publishers: "
                                                            "unlabelled commands refused (a dead one stays "
                                                            "in the graph until its lease expires)")
        elif self.braking:
            st.level, st.message = DiagnosticStatus.ERROR, "no fresh command: braking"
        elif c["steps_braked"] or c["steps_held"]:
            st.level, st.message = DiagnosticStatus.WARN, (f"{c['steps_held']} held and {c['steps_braked']} "
                                                           f"braked of {c['steps']} steps")
        else:
            st.level, st.message = DiagnosticStatus.OK, f"{self.mode}: {c['steps']} steps"
        st.values = [KeyValue(key=k, value=str(v)) for k, v in c.items()]
        if self.latencies_s:
            lat = np.asarray(self.latencies_s) * 1e6
            st.values += [KeyValue(key=f"command_latency_{name}_us", value=f"{v:.0f}") for name, v in
                          (("p50", np.median(lat)), ("p99", np.percentile(lat, 99)), ("max", lat.max()))]
            st.values.append(KeyValue(key="command_latency_samples", value=str(len(lat))))
        arr.status = [st]
        self.diag_pub.publish(arr)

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


def main(args=None) -> int:
    return spin_node(SimNode, args, cleanup=lambda node: node.plant.close(), schema_node=SIM, doc=__doc__)


if __name__ == "__main__":
    import sys
    sys.exit(main())
