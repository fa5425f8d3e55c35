"""The controller's telemetry as ROS messages: ~/energy and ~/solver (Float64MultiArray with their
fields as labels), ~/external_torque (JointState effort) and its /diagnostics status. Shared by
controller_node and control_node; it reads a tick's Telemetry and loads no controller."""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ..failsafe import StatusWindow
from ..params import safety_loosening
from .ros_common import s_to_stamp


ENERGY_FIELDS = ["distance_m", "approach_speed_m_s", "equivalent_mass_kg", "indicator_J",
                 "energy_limit_J", "zone", "slack_J", "robot_indicator_J", "robot_share_J", "yielding", "t_s",
                 "position_margin_m"]
SOLVER_FIELDS = ["t_s", "outcome", "iterations", "linearisations", "solve_time_us", "tick_time_us",
                 "joint_slack_max", "energy_slack_max", "position_error_m", "orientation_error_rad",
                 "contact_active", "contact_joint", "contact_force_N"]   # joint 1-based (0: none), ‖F̂‖ (NaN: none)


def multiarray(rows, labels, row_label) -> Float64MultiArray:
    m = Float64MultiArray()
    data = np.asarray(rows, float).reshape(-1, len(labels))
    m.layout.dim = [MultiArrayDimension(label=row_label, size=data.shape[0], stride=data.size),
                    MultiArrayDimension(label=",".join(labels), size=len(labels), stride=len(labels))]
    m.data = data.ravel().tolist()
    return m


def external_torque_message(tel, t: float, names) -> JointState:
    """~/external_torque: the momentum observer's residual r ≈ τ_ext [N·m] of the tick at t, as
    effort (Franka's tau_ext_hat_filtered)."""
    msg = JointState()
    s_to_stamp(t, msg.header.stamp)
    msg.name = list(names)
    msg.effort = tel.contact.residual_N_m.tolist()
    return msg


def contact_values(tel) -> list:
    """/diagnostics key-values of the tick's contact view."""
    c = tel.contact
    out = [KeyValue(key="contact", value="yes" if c.active else ("releasing" if c.reacting else "no")),
           KeyValue(key="external_torque_N_m", value=", ".join(f"{x:.2f}" for x in c.residual_N_m))]
    if c.link:
        f = c.force_N
        out += [KeyValue(key="contact_link", value=c.link),   # F̂'s link, estimated unless a pair is seen
                KeyValue(key="contact_on_or_beyond_link", value=c.loaded_link),
                KeyValue(key="contact_force_N", value=f"{c.force_norm_N:.1f} [{f[0]:+.1f}, {f[1]:+.1f}, {f[2]:+.1f}]"),
                KeyValue(key="contact_identified_by", value=c.method)]
    return out


def energy_message(tel, t: float) -> Float64MultiArray:
    """~/energy: one row per pair of the tick at t (ENERGY_FIELDS), the pair names as row label."""
    return multiarray([[p.distance_m, p.approach_speed_m_s, p.equivalent_mass_kg, p.indicator_J,
                        p.energy_limit_J, p.zone, p.slack, p.robot_indicator_J, p.robot_share_J,
                        float(p.yielding), t, p.position_margin_m] for p in tel.pairs], ENERGY_FIELDS,
                      ";".join(f"{p.frame}/{p.obstacle}" for p in tel.pairs))


def solver_message(tel, t: float, tick_us: float) -> Float64MultiArray:
    """~/solver: the tick's outcome and solver figures (SOLVER_FIELDS), its status as row label."""
    c = tel.contact
    contact = [0.0, 0.0, math.nan] if c is None else [float(c.active), c.joint + 1.0, c.force_norm_N]
    return multiarray([[t, float(tel.outcome), tel.iterations, tel.linearisations, tel.solve_time_s * 1e6,
                        tick_us, tel.joint_slack_max, tel.energy_slack_max, tel.position_error_m,
                        tel.orientation_error_rad, *contact]], SOLVER_FIELDS, tel.status)


def controller_diagnostic(name: str, status: StatusWindow, tel, startup, cfg, track_counts: dict) -> DiagnosticStatus:
    """The controller's /diagnostics status: the ticks' window, loosened safety, obstacle counts,
    the newest tick's pairs. Each node adds what only it knows."""
    st = DiagnosticStatus(name=name, hardware_id="lwr4")
    level, message, values = status.report()
    st.level, st.message = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)[level], message
    if tel is None:
        st.level, st.message = DiagnosticStatus.WARN, "waiting for joint_states"
    st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    loose = safety_loosening(startup, cfg)
    if loose:
        st.values.append(KeyValue(key="safety loosened since start-up", value="; ".join(loose)))
        if st.level == DiagnosticStatus.OK:
            st.level = DiagnosticStatus.WARN
        st.message = f"safety loosened beyond the start-up values ({'; '.join(loose)}); {st.message}"
    for name, counts in track_counts.items():   # rejections and re-acquisitions since start, per obstacle
        st.values += [KeyValue(key=f"{name} {k}", value=str(v)) for k, v in counts.items() if v]
    if tel is not None:
        stale = [p.obstacle for p in tel.pairs if p.track != "tracking"]
        if stale:
            st.values += [KeyValue(key="obstacles_not_tracking", value=", ".join(sorted(set(stale))))]
        st.values += [KeyValue(key="status", value=tel.status)]
        if tel.contact is not None:
            st.values += contact_values(tel)
        for p in tel.pairs:
            st.values += [KeyValue(key=f"{p.frame}/{p.obstacle} distance_m", value=f"{p.distance_m:.4f}"),
                          KeyValue(key=f"{p.frame}/{p.obstacle} S_J", value=f"{p.indicator_J:.5f}"),
                          KeyValue(key=f"{p.frame}/{p.obstacle} E_limit_J", value=f"{p.energy_limit_J:.5f}")]
    return st
