"""The schema on a real rclpy node: descriptors, validation on declare and set, joint mapping."""
import numpy as np
import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from energy_safety_controller.params import CONTROLLER, specs_for
from energy_safety_controller.ros.ros_common import JointOrder, SchemaParameters, descriptor


@pytest.fixture(scope="module")
def ros():
    rclpy.init(args=["--ros-args", "-p", "human_node:human.keypoint_count:=11"])   # human_node's person
    yield
    rclpy.try_shutdown()


def test_descriptors_carry_unit_range_and_read_only():
    by = {s.name: descriptor(s) for s in specs_for(CONTROLLER)}
    d = by["safety.E_safe_J"]
    assert d.type == ParameterType.PARAMETER_DOUBLE and "[J]" in d.description
    assert d.floating_point_range[0].from_value == 0.0 and not d.read_only
    assert by["control_period_s"].read_only
    assert by["solver.max_iter"].integer_range[0].from_value == 10


def test_changes_are_validated_and_staged(ros):
    node = Node("schema_test_node")
    staged = []
    params = SchemaParameters(node, CONTROLLER, staged.append)
    try:
        r = node.set_parameters([Parameter("safety.E_safe_J", value=0.02)])[0]
        assert r.successful and staged[-1]["safety.E_safe_J"] == 0.02
        r = node.set_parameters([Parameter("safety.d_safe_m", value=1.6)])[0]
        assert not r.successful and "safety.d_max_m" in r.reason
        assert params.config["safety.d_safe_m"] == 0.8 and len(staged) == 1
        r = node.set_parameters_atomically([Parameter("safety.d_safe_m", value=1.6),
                                            Parameter("safety.d_max_m", value=2.5)])
        assert r.successful and staged[-1]["safety.d_max_m"] == 2.5
        r = node.set_parameters([Parameter("control_period_s", value=0.002)])[0]
        assert not r.successful
    finally:
        node.destroy_node()


def test_invalid_override_fails_the_declaration(ros):
    with pytest.raises(InvalidParameterValueException):
        node = Node("schema_bad_node", parameter_overrides=[Parameter("safety.E_safe_J", value=-1.0)])
        try:
            SchemaParameters(node, CONTROLLER)
        finally:
            node.destroy_node()


def test_joint_states_are_mapped_by_name_in_any_order():
    order = JointOrder(["a", "b", "c"])
    assert np.allclose(order.pick(["c", "a", "b"], [3.0, 1.0, 2.0]), [1, 2, 3])
    with pytest.raises(KeyError):
        order.pick(["a", "b"], [1.0, 2.0])


def test_an_empty_list_in_a_params_file_is_the_empty_list_and_related_values_load_together(tmp_path):
    """rcl cannot type `[]`: it arrived NOT_SET and the default stayed (a scenario without
    obstacles ran with the default one, unseen, in conservative mode). And a file that changes
    two related values (safety.frames with safety.control_points_m) must not fail on the order
    of their declaration."""
    f = tmp_path / "p.yaml"
    f.write_text("empty_list_node:\n  ros__parameters:\n"
                 "    obstacles:\n      names: []\n      topics: []\n      radii_m: []\n"
                 "      max_speed_m_s: []\n      max_acceleration_m_s2: []\n"
                 "    safety:\n      frames: [\"lwr_ee\"]\n      control_points_m: [0.0, 0.0, 0.0]\n")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(f)])
    try:
        node = Node("empty_list_node", context=ctx)
        params = SchemaParameters(node, CONTROLLER)
        assert params.config["obstacles.names"] == [] and params.config["obstacles.radii_m"] == []
        assert params.config["safety.frames"] == ["lwr_ee"]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_observer_residual_and_the_contact_go_out_with_units():
    """~/external_torque carries r per joint as effort; /diagnostics names the contact's link, F̂
    and how it was identified."""
    from energy_safety_controller.contact import ContactState
    from energy_safety_controller.controller import Telemetry
    from energy_safety_controller.ros.telemetry_messages import contact_values, external_torque_message
    r = np.array([0.5, -12.0, 1.0, 3.0, 0.1, 0.0, 0.2])
    tel = Telemetry(1.25, contact=ContactState(r, active=True, reacting=True, joint=3, link="lwr_link_4",
                                               force_N=np.array([3.0, -40.0, 0.0]), method="wrench",
                                               loaded_joint=2, loaded_link="lwr_link_3"))
    msg = external_torque_message(tel, 1.25, [f"j{i}" for i in range(7)])
    assert list(msg.effort) == r.tolist() and msg.name[6] == "j6"
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 250_000_000
    kv = {v.key: v.value for v in contact_values(tel)}
    assert kv["contact"] == "yes" and kv["contact_link"] == "lwr_link_4" and kv["contact_identified_by"] == "wrench"
    assert kv["contact_force_N"].startswith("40.1 [+3.0, -40.0, +0.0]")
    assert kv["contact_on_or_beyond_link"] == "lwr_link_3"   # what r shows; contact_link is the estimate
    assert {v.key: v.value for v in contact_values(Telemetry(0.0, contact=ContactState(np.zeros(7))))}["contact"] == "no"


def _pose_msg(frame, xyz=(0.5, 0.0, 0.4), wxyz=(1.0, 0.0, 0.0, 0.0)):
    from geometry_msgs.msg import PoseStamped
    m = PoseStamped()
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y, m.pose.position.z = xyz
    o = m.pose.orientation
    o.w, o.x, o.y, o.z = wxyz
    return m


def test_a_target_pose_message_is_taken_in_the_base_frame_with_a_unit_quaternion_else_refused():
    """The frame is the base frame (a target in another frame would be tracked as if it were in it),
    and the quaternion is unit to QUATERNION_NORM_TOLERANCE (normalised): the unset (0, 0, 0, 0)
    and a quaternion of another norm are refused with a reason, not normalised into a rotation."""
    from energy_safety_controller.ros.ros_common import QUATERNION_NORM_TOLERANCE, pose_target
    h = 2 ** -0.5
    p, R, why = pose_target(_pose_msg("lwr_base_link", wxyz=(h, 0.0, 0.0, h * (1 + 1e-6))), "lwr_base_link")
    assert why is None and np.array_equal(p, [0.5, 0.0, 0.4])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    for frame, wxyz, says in (("world", (1.0, 0.0, 0.0, 0.0), "frame 'world' rejected"),
                              ("", (1.0, 0.0, 0.0, 0.0), "frame '' rejected"),
                              ("lwr_base_link", (0.0, 0.0, 0.0, 0.0), "quaternion norm 0"),
                              ("lwr_base_link", (2.0, 0.0, 0.0, 0.0), "quaternion norm 2"),
                              ("lwr_base_link", (1.0 + 3 * QUATERNION_NORM_TOLERANCE, 0.0, 0.0, 0.0), "quaternion norm"),
                              ("lwr_base_link", (float("nan"), 0.0, 0.0, 1.0), "quaternion norm nan")):
        p, R, why = pose_target(_pose_msg(frame, wxyz=wxyz), "lwr_base_link")
        assert p is None and R is None and why is not None and says in why and "\n" not in why, (frame, wxyz, why)
    p, R, why = pose_target(_pose_msg("lwr_base_link", xyz=(float("nan"), 0.0, 0.4)), "lwr_base_link")
    assert p is None and R is None and "non-finite position" in why


@pytest.mark.parametrize("node_module", ["controller_node", "sim_node", "obstacle_node", "human_node", "control_node"])
def test_a_nodes_outputs_put_nothing_in_its_wait_set(ros, node_module):
    """rclpy gives each publisher two QoS event handlers by default (incompatible QoS, incompatible
    type: a log line), two waitables that every spin_once adds to its wait set and polls. Our outputs
    carry none (the subscriber's side reports a mismatch itself); the inputs keep theirs."""
    import importlib
    mod = importlib.import_module(f"energy_safety_controller.ros.{node_module}")
    cls = next(c for c in vars(mod).values() if isinstance(c, type) and issubclass(c, Node) and c is not Node
               and c.__module__ == mod.__name__)
    node = cls()
    try:
        ours = [p for p in node.publishers if p.topic_name != "/parameter_events"]
        assert ours, node_module
        assert all(not p.event_handlers for p in ours), [p.topic_name for p in ours if p.event_handlers]
        assert all(s.event_handlers for s in node.subscriptions if s.topic_name != "/clock")
    finally:
        if hasattr(node, "shutdown"):
            node.shutdown()
        if hasattr(node, "plant"):
            node.plant.close()
        node.destroy_node()
