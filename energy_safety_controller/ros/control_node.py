"""control_node: the robot's process — the PyBullet LWR4 and the SafetyController in one 1 kHz loop.

As ros2_control_node (and the authors' Orocos deployer): a dedicated loop runs read → update →
write against absolute deadlines (control_loop.ControlLoop); the executor serves ROS. The loop
runs in a process of its own that this node spawns and owns (loop.host process: an interpreter
to itself, no GIL shared with a callback; robot_process.py) or in a thread here (loop.host
thread). Inputs (obstacles, keypoints, target poses, parameters) are validated here, in the
executor, and reach the loop between two ticks. The loop hands every period over; the executor
takes them at loop.publish_rate_hz into joint_states, ~/energy, ~/solver, /clock, the plant log
(loop.plant_log_path) and the statistics on /diagnostics. Nothing the loop does waits on a lock,
a reader or a publish. loop.mode fast: no sleeping.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from .. import realtime
from ..failsafe import StatusWindow
from ..params import COMPOSED, runtime_change_refused
from ..robot_process import make_host
from ..run_log import RunRecorder
from ..tracks import malformed_sample
from .ros_common import (OBSTACLE_SUB, RELIABLE, SchemaParameters, create_output, keypoint_array, pose_target,
                         s_to_stamp, sample_stamp, spin_node)
from .telemetry_messages import controller_diagnostic, energy_message, external_torque_message, solver_message

STATS_WINDOW = 10_000   # periods behind the /diagnostics statistics (10 s at 1 kHz)


class ControlNode(Node):
    def __init__(self):
        super().__init__("control_node")
        self.params = SchemaParameters(self, COMPOSED, self._on_config, runtime_change_refused)
        cfg = self.startup = self.params.config
        self.person = bool(cfg["human.keypoint_count"])
        self.host = make_host(cfg)            # the robot side: its own process, or a thread here
        info = self.host.info
        self.joint_names, self.dt = info["joint_names"], info["dt"]
        bodies = (list(cfg["obstacles.names"]) + list(cfg["sim.unseen_names"])
                  + (list(cfg["human.segment_names"]) if self.person else []))
        self.recorder = RunRecorder(self.joint_names, bodies, info["links"])
        self.record = bool(cfg["loop.plant_log_path"])
        self.status = StatusWindow()
        self.last_tel, self.last_tel_t = None, math.nan
        self.latest_t = 0.0                   # robot time of the newest period (the controller clock)
        self.rejections = {"malformed": 0, "off_clock_or_frame": 0}
        self.window = {k: deque(maxlen=STATS_WINDOW) for k in ("exec_s", "lateness_s", "cycle_s")}
        self.max_backlog = 0
        self.failure = None                   # the robot side's fault, if it failed
        self.js_pub = create_output(self, JointState, "joint_states", RELIABLE)
        self.clock_pub = create_output(self, ClockMsg, "/clock", RELIABLE)
        self.energy_pub = create_output(self, Float64MultiArray, "~/energy", RELIABLE)
        self.solver_pub = create_output(self, Float64MultiArray, "~/solver", RELIABLE)
        self.external_torque_pub = create_output(self, JointState, "~/external_torque", RELIABLE)
        self.diag_pub = create_output(self, DiagnosticArray, "/diagnostics", 10)
        for name, topic in zip(cfg["obstacles.names"], cfg["obstacles.topics"]):
            self.create_subscription(PointStamped, topic,
                                     lambda msg, n=name, tp=topic: self._on_obstacle(n, tp, msg), OBSTACLE_SUB)
        if self.person:
            self.create_subscription(PoseArray, cfg["human.topic"], self._on_keypoints, OBSTACLE_SUB)
        self.create_subscription(PoseStamped, "~/target_pose", self._on_target, 10)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / cfg["loop.publish_rate_hz"], self._drain, clock=wall)
        self.create_timer(1.0, self._publish_diagnostics, clock=wall)
        self.get_logger().info(f"control_node ready: {cfg['loop.mode']} at {1.0 / self.dt:.0f} Hz, "
                               f"{info['obstacles']} obstacle(s), safety "
                               f"{'on' if cfg['safety.enabled'] else 'off'}, the loop in a {self.host.kind}")

    @property
    def done(self) -> bool:
        """The loop ended (loop.duration_s reached, or a fault): spin_node exits."""
        return self.host.done

    # -- inputs (executor thread): validated here, handed over between two ticks ------------------
    def _on_config(self, cfg):
        self.host.send(("config", cfg))        # applied at the start of the next tick
        if self.record:
            self.recorder.add_parameters(self.latest_t + self.dt, cfg.as_dict())

    def _stamp(self, what, header):
        stamp, why = sample_stamp(what, header, self.startup["base_frame"], self.latest_t,
                                  self.params.config["obstacles.max_stamp_offset_s"])
        if why is not None:
            self.rejections["off_clock_or_frame"] += 1
            self.get_logger().error(why, throttle_duration_sec=2.0)
        return stamp

    def _on_obstacle(self, name, topic, msg: PointStamped):
        stamp = self._stamp(f"obstacle '{name}'", msg.header)
        if stamp is None:
            return
        p = np.array([msg.point.x, msg.point.y, msg.point.z], float)
        why = malformed_sample(name, p, stamp)
        if why is not None:
            self.rejections["malformed"] += 1
            self.get_logger().error(f"{why} (fail-safe: last valid sample kept)", throttle_duration_sec=2.0)
            return
        self.host.send(("obstacle", name, p, stamp))
        if self.record:
            self.recorder.add_obstacle(topic, stamp, p)

    def _on_keypoints(self, msg: PoseArray):
        cfg = self.startup
        stamp = self._stamp(f"person '{cfg['human.name']}'", msg.header)
        if stamp is None:
            return
        kp = keypoint_array(msg)
        if kp.shape != (cfg["human.keypoint_count"], 3) or np.any(np.isinf(kp)):
            self.rejections["malformed"] += 1
            self.get_logger().error(f"person: {len(kp)} keypoints (finite or NaN: occluded), expected "
                                    f"{cfg['human.keypoint_count']}; frame ignored", throttle_duration_sec=2.0)
            return
        self.host.send(("keypoints", kp, stamp))
        if self.record:
            self.recorder.add_keypoints(cfg["human.topic"], stamp, kp)

    def _on_target(self, msg: PoseStamped):
        p, R, why = pose_target(msg, self.startup["base_frame"])
        if why is not None:
            self.rejections["malformed"] += 1
            self.get_logger().error(f"{why}; ignored (the last valid target kept)", throttle_duration_sec=2.0)
            return
        self.host.send(("target", p, R))

    # -- outputs (executor thread) ------------------------------------------------------------------
    def _drain(self, everything=False):
        """Take the periods the loop handed over since the last call (a thread host: while the
        loop is not in a period, as they share the GIL); publish the newest."""
        periods = self.host.take(everything)
        self.max_backlog = max(self.max_backlog, len(periods))
        newest = None
        for p in periods:
            newest = p
            if self.record:
                self.recorder.add(p)
            self.window["exec_s"].append(p.exec_s)
            self.window["cycle_s"].append(p.cycle_s)
            self.window["lateness_s"].append(p.lateness_s)
            if p.telemetry is not None:
                self.status.add(p.telemetry)
                self.last_tel, self.last_tel_t = p.telemetry, p.t_s
        while self.host.warnings:
            self.get_logger().warn(self.host.warnings.popleft(), throttle_duration_sec=1.0)
        if self.host.failed and self.failure is None:
            self.failure = self.host.failed
            self.get_logger().error(f"the robot side failed: {self.failure}")
        if newest is None:
            return
        self.latest_t = newest.t_s
        js = JointState()
        s_to_stamp(newest.t_s, js.header.stamp)
        js.name = self.joint_names
        js.position, js.velocity = newest.q.tolist(), newest.qd.tolist()
        if newest.tau_applied is not None:
            js.effort = newest.tau_applied.tolist()
        self.js_pub.publish(js)
        clk = ClockMsg()
        s_to_stamp(newest.t_s, clk.clock)
        self.clock_pub.publish(clk)
        tel = self.last_tel
        if tel is not None and self.energy_pub.get_subscription_count() > 0:
            self.energy_pub.publish(energy_message(tel, self.last_tel_t))
        if tel is not None and self.solver_pub.get_subscription_count() > 0:
            self.solver_pub.publish(solver_message(tel, self.last_tel_t, newest.exec_s * 1e6))
        if tel is not None and tel.contact is not None and self.external_torque_pub.get_subscription_count() > 0:
            self.external_torque_pub.publish(external_torque_message(tel, self.last_tel_t, self.joint_names))

    def loop_statistics(self) -> dict:
        """ros2_control's figures over the last STATS_WINDOW periods, and the run's counts."""
        s = self.host.counts()
        periods = s.get("periods", 0)
        out = {k: s.get(k, 0) for k in ("periods", "commanded", "held", "braked", "overruns", "missed_periods",
                                        "max_consecutive_misses", "update_faults")}
        out["missed_fraction"] = (out["held"] + out["braked"]) / periods if periods else 0.0
        out["ring_backlog_max"] = self.max_backlog
        for key in ("exec_s", "lateness_s", "cycle_s"):
            a = np.asarray(self.window[key], float)
            a = a[np.isfinite(a)]
            if a.size:
                out[f"{key[:-2]}_mean_us"] = float(a.mean()) * 1e6
                out[f"{key[:-2]}_std_us"] = float(a.std()) * 1e6
                out[f"{key[:-2]}_p99_us"] = float(np.percentile(a, 99)) * 1e6
        return out

    def _publish_diagnostics(self):
        realtime.collect_young()
        cfg = self.params.config
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        ctrl = controller_diagnostic("energy_safety_controller: controller", self.status, self.last_tel,
                                     self.startup, cfg, self.host.track_counts())
        if any(self.rejections.values()):
            ctrl.values.append(KeyValue(key="inputs rejected", value=str(self.rejections)))
        st = DiagnosticStatus(name="energy_safety_controller: control loop", hardware_id="lwr4")
        stats = self.loop_statistics()
        st.values = [KeyValue(key=k, value=f"{v:.1f}" if isinstance(v, float) else str(v)) for k, v in stats.items()]
        st.values += [KeyValue(key="settings refused", value=w) for w in self.host.settings_warnings]
        if self.failure:
            st.values.append(KeyValue(key="robot side failed", value=self.failure))
        period_us = self.dt * 1e6
        missed, cycle = stats["missed_fraction"], stats.get("cycle_p99_us", stats.get("exec_p99_us", 0.0))
        text = (f"{stats['periods']} periods, {missed:.2%} missed ({stats['overruns']} overruns, at most "
                f"{stats['max_consecutive_misses']} in a row), cycle p99 {cycle:.0f} us of {period_us:.0f} us")
        if missed > cfg["diagnostics.missed_fraction_error"] or cycle > cfg["diagnostics.cycle_time_error_fraction"] * period_us:
            st.level = DiagnosticStatus.ERROR
        elif missed > cfg["diagnostics.missed_fraction_warn"] or cycle > cfg["diagnostics.cycle_time_warn_fraction"] * period_us:
            st.level = DiagnosticStatus.WARN
        else:
            st.level = DiagnosticStatus.OK
        st.message = text
        arr.status = [ctrl, st]
        self.diag_pub.publish(arr)

    # -- end ----------------------------------------------------------------------------------------
    def shutdown(self):
        """Stop the loop at its next period, take what it left, write the plant log."""
        summary = self.host.stop()
        try:
            self._drain(everything=True)
        except Exception:  # noqa: BLE001 - the context may be going down: the log still gets the periods
            for p in self.host.take(everything=True):
                self.recorder.add(p)
        path = self.startup["loop.plant_log_path"]
        if path:
            self.recorder.loop_stats = summary or {}
            self.recorder.save(path)
        self.host.close()
        if self.host.failed:
            raise RuntimeError(f"the robot side failed: {self.host.failed}")


def main(args=None) -> int:
    return spin_node(ControlNode, args, cleanup=lambda node: node.shutdown(), schema_node=COMPOSED, doc=__doc__)


if __name__ == "__main__":
    import sys
    sys.exit(main())
