"""ROS glue shared by the nodes: schema → declared parameters, message ↔ numpy, QoS."""
from __future__ import annotations

import gc
import math
import os
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..params import BY_NAME, Config, ParameterError, _check_value, answered_stamp_ns, default, specs_for

_TYPES = {"double": (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE),
          "int": (ParameterType.PARAMETER_INTEGER, Parameter.Type.INTEGER),
          "bool": (ParameterType.PARAMETER_BOOL, Parameter.Type.BOOL),
          "string": (ParameterType.PARAMETER_STRING, Parameter.Type.STRING),
          "double_array": (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY),
          "int_array": (ParameterType.PARAMETER_INTEGER_ARRAY, Parameter.Type.INTEGER_ARRAY),
          "string_array": (ParameterType.PARAMETER_STRING_ARRAY, Parameter.Type.STRING_ARRAY)}

# Lockstep: every state and every command must arrive, in order.
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
# The controller's joint_states: the newest state only. In lockstep one state is pending at a time;
# in real time a controller slower than the sim answers the newest state, never a queue of old ones.
STATE_SUB = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
# Obstacles: latched on the publisher side; subscribers stay VOLATILE so that any publisher matches.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)
OBSTACLE_SUB = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)

# Our outputs carry no QoS event handlers. rclpy gives each publisher two by default (incompatible
# QoS, incompatible type: a log line each), two waitables that every spin_once adds to its wait set
# and polls, and in lockstep the sim and the controller spin several times a step. A subscriber's
# side reports such a mismatch itself; our subscriptions keep theirs.
_OUTPUT_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


def create_output(node, msg_type, topic: str, qos):
    """A publisher of the node's outputs (no QoS event handlers, see above)."""
    return node.create_publisher(msg_type, topic, qos, event_callbacks=_OUTPUT_EVENTS)


def descriptor(spec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.type][0], read_only=spec.read_only,
                            description=f"{spec.description} [{spec.unit}]")
    if spec.range and spec.type == "double":
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                     to_value=float(spec.range[1]), step=0.0)]
    elif spec.range and spec.type == "int":
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]),
                                        step=1)]
    constraints = []
    if spec.range and spec.type in ("double_array", "int_array"):
        constraints.append(f"each element in [{spec.range[0]}, {spec.range[1]}]")
    if spec.choices:
        constraints.append("one of " + ", ".join(spec.choices))
    if spec.length:
        constraints.append(f"{spec.length} elements")
    if spec.multiple_of:
        constraints.append(f"length a multiple of {spec.multiple_of}")
    d.additional_constraints = "; ".join(constraints)
    return d


class SchemaParameters:
    """Declares a node's parameters from the schema and validates every change against it.

    The on-set callback is registered before the declarations, so overrides from
    --params-file are validated too. A change is checked as current values + candidates
    (cross-field rules included); on success `on_change(Config)` receives the new snapshot.
    """

    def __init__(self, node, schema_node: str, on_change=None, refuse=None):
        self.node, self.schema_node, self.on_change = node, schema_node, on_change
        self.refuse = refuse  # refuse(current Config, new Config) -> reason or None, for live changes
        self.values = {p.name: default(p, schema_node) for p in specs_for(schema_node)}
        self._declaring = True
        node.add_on_set_parameters_callback(self._on_set)
        for spec in specs_for(schema_node):
            value = default(spec, schema_node)
            if isinstance(value, list) and not value:
                value = _TYPES[spec.type][1]  # typed, unset: rclpy cannot type an empty list
            node.declare_parameter(spec.name, value, descriptor(spec))
        self._declaring = False
        self.config = Config(schema_node, self.values)

    def _on_set(self, params) -> SetParametersResult:
        names = set(self.values)
        updates = {}
        for p in params:
            if p.name not in names:
                continue  # e.g. use_sim_time
            if p.type_ == Parameter.Type.NOT_SET:
                # a params file's `name: []` arrives untyped (rcl cannot type an empty list): for an
                # array parameter it is the empty list, not "keep the default"
                if BY_NAME[p.name].type.endswith("_array"):
                    updates[p.name] = []
                continue
            v = p.value
            updates[p.name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
        try:
            if self._declaring:
                # one value at a time: the cross-field rules are checked once every value is in
                # (a params file may change two related values; declaration order would split them)
                cfg = None
                updates = {k: _check_value(BY_NAME[k], v) for k, v in updates.items()}
            else:
                cfg = Config(self.schema_node, {**self.values, **updates})
        except ParameterError as e:
            return SetParametersResult(successful=False, reason=str(e))
        why = None if self._declaring or self.refuse is None else self.refuse(self.config, cfg)
        if why:
            return SetParametersResult(successful=False, reason=why)
        self.values.update(updates)
        if not self._declaring:
            self.config = cfg
            if self.on_change is not None and updates:
                self.on_change(cfg)
        return SetParametersResult(successful=True, reason="")


def node_usage(prog: str, doc: str, schema_node: str) -> str:
    """--help text of a node: what it does, how to run it, its parameters from the schema."""
    lines = [f"usage: {prog} [--ros-args [--params-file FILE] [-p NAME:=VALUE] ...]", "",
             doc.strip().splitlines()[0], "", "parameters (name [unit] default: description):"]
    for spec in specs_for(schema_node):
        ro = " (read-only)" if spec.read_only else ""
        lines.append(f"  {spec.name} [{spec.unit}] {default(spec, schema_node)!r}{ro}: {spec.description}")
    return "\n".join(lines)


def check_cli(argv, prog: str, doc: str, schema_node: str):
    """(exit code or None): --help before --ros-args, and params files that do not exist."""
    import sys
    argv = list(sys.argv if argv is None else argv)
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in own or "--help" in own:
        print(node_usage(prog, doc, schema_node))
        return 0
    for i, a in enumerate(argv[:-1]):
        if a == "--params-file" and not Path(argv[i + 1]).is_file():
            print(f"{prog}: error: --params-file {argv[i + 1]}: no such file", file=sys.stderr)
            return 2
    if own:
        print(f"{prog}: error: unexpected arguments {own} (ROS arguments go after --ros-args)", file=sys.stderr)
        return 2
    return None


SPIN_PERIOD_S = 0.1   # the spin loop looks at Ctrl-C/SIGTERM at least this often


def make_executor(kind: str, context):
    """The executor named by ros.executor, for one node's context."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def spin_node(factory, args=None, cleanup=None, schema_node=None, doc="") -> int:
    """One node's life: init, spin until Ctrl-C or shutdown, clean up (Jazzy: no context manager).

    Returns the exit code. Ctrl-C and SIGTERM set a flag that the spin loop reads between
    callbacks (SPIN_PERIOD_S at most): a callback is never cut in half, nothing is raised inside
    the executor, and an rcl error raised while the context is already shutting down is not a
    fault. The loop calls spin_once: EventsExecutor.spin() busy-waits in this Jazzy wheel. A node
    whose `done` attribute turns true (its work ended) ends the spin too."""
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    prog = Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "node"
    if schema_node is not None:
        code = check_cli(args, prog, doc, schema_node)
        if code is not None:
            return code
    import signal

    from rclpy.signals import SignalHandlerOptions

    stop = []
    # Python's own handlers, not rclpy's (which shuts the context down under a running wait set)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    node = executor = None
    try:
        node = factory()
        params = getattr(node, "params", None)
        kind = params.config["ros.executor"] if params is not None else "single_threaded"
        executor = make_executor(kind, node.context)
        executor.add_node(node)
        while not stop and node.context.ok() and not getattr(node, "done", False):
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: BLE001 - report in one line, never a traceback on shutdown
        if rclpy.ok() and not stop:
            print(f"{prog}: error: {type(e).__name__}: {e}", file=sys.stderr)
            if os.environ.get("ESC_TRACEBACK"):
                import traceback
                traceback.print_exc()
            return 1
    finally:
        failed = None
        if node is not None:
            try:
                if executor is not None:
                    executor.shutdown()
                if cleanup is not None:
                    cleanup(node)
            except Exception as e:  # noqa: BLE001 - the node's own clean-up (a log to write) failed: say so
                failed = e
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - already shutting down
                pass
        rclpy.try_shutdown()
        # The interpreter's exit collects the whole heap (numpy, pinocchio, DDS bindings) more than
        # once: 0.2-0.25 s on this 2-core machine, half of Ctrl-C's 0.5 s. Frozen, the heap is left
        # to reference counts and the OS; the node's own clean-up (the plant log) is done by now.
        gc.freeze()
    if failed is not None:
        print(f"{prog}: error at shutdown: {type(failed).__name__}: {failed}", file=sys.stderr)
        return 1
    return 0


def stamp_to_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def sample_stamp(what: str, header, base_frame: str, now_s: float, max_offset_s: float):
    """(stamp [s], None) of an input sample, or (None, why) when its frame is not the base frame
    or its stamp lies farther than `max_offset_s` from the consumer's clock `now_s`."""
    if header.frame_id != base_frame:
        return None, f"{what}: frame '{header.frame_id}' rejected; publish points in '{base_frame}'"
    stamp = stamp_to_s(header.stamp)
    if abs(stamp - now_s) > max_offset_s:
        return None, (f"{what}: stamp is {stamp - now_s:+.3f} s off the controller clock; "
                      "publish with use_sim_time (sample rejected)")
    return stamp, None


def keypoint_array(msg) -> np.ndarray:
    """(K, 3) positions of a PoseArray's poses."""
    return np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], float).reshape(-1, 3)


QUATERNION_NORM_TOLERANCE = 1e-3   # a target's |‖q‖ − 1| taken (then normalised); beyond it refused


def pose_target(msg, base_frame: str):
    """(position, rotation matrix, None) of a PoseStamped target in `base_frame`, its quaternion
    normalised; or (None, None, why): another frame (it would be tracked as if in the base frame),
    a quaternion off unit norm by more than QUATERNION_NORM_TOLERANCE (the unset (0, 0, 0, 0)
    among them: Eigen would turn it into the identity), or what controller.target_pose_problem
    refuses (a non-finite position)."""
    import pinocchio as pin  # noqa: PLC0415 - the nodes that take no target do not load it
    from ..controller import target_pose_problem  # noqa: PLC0415 - nor the controller
    if msg.header.frame_id != base_frame:
        return None, None, f"target pose: frame '{msg.header.frame_id}' rejected; publish targets in '{base_frame}'"
    o, p = msg.pose.orientation, msg.pose.position
    norm = math.sqrt(o.w * o.w + o.x * o.x + o.y * o.y + o.z * o.z)
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        return None, None, (f"target pose: quaternion norm {norm:.6g}, expected 1 ± {QUATERNION_NORM_TOLERANCE:g} "
                            "((0, 0, 0, 0) is an unset orientation)")
    position, R = np.array([p.x, p.y, p.z]), pin.Quaternion(o.w, o.x, o.y, o.z).normalized().toRotationMatrix()
    why = target_pose_problem(position, R)        # a NaN or infinite position
    return (None, None, why) if why else (position, R, None)


def s_to_stamp(t: float, msg_stamp) -> None:
    ns = int(round(t * 1e9))
    msg_stamp.sec, msg_stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000


class JointOrder:
    """Maps JointState names (any order) to the configured joint order."""

    def __init__(self, joint_names):
        self.names = list(joint_names)
        self._key, self._idx = None, None

    def pick(self, msg_names, values) -> np.ndarray:
        key = tuple(msg_names)
        if key != self._key:
            missing = [n for n in self.names if n not in key]
            if missing:
                raise KeyError(f"joint_states lacks joints {missing}")
            self._key, self._idx = key, [key.index(n) for n in self.names]
        return np.array([values[i] for i in self._idx], float)


def answered_step(msg, dt: float):
    """The step index whose state a command answers, from its layout label (None: unlabelled)."""
    ns = answered_stamp_ns(msg.layout.dim)
    return None if ns is None else int(round(ns * 1e-9 / dt))
