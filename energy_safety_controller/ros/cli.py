"""ros2lite: the few ros2cli verbs this pip-only install lacks (`ros2 topic|param|bag` on a full one).

  ros2lite topic list
  ros2lite topic echo TOPIC [--once] [--field a.b] [--count N] [--timeout S]
  ros2lite topic hz TOPIC [--window S]
  ros2lite param list NODE
  ros2lite param get NODE NAME
  ros2lite param set NODE NAME VALUE        (VALUE as YAML: 0.02, true, [1.0, 2.0], text)
  ros2lite bag info BAG

Built on rclpy (graph, subscriptions, the rcl_interfaces parameter services), the messages'
own introspection (get_fields_and_field_types) and rosbags; no protocol of its own.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path


def _message_class(msgtype: str):
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def to_plain(msg):
    """A message as nested dicts and lists, by its own field introspection."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or hasattr(msg, "tolist"):
        return [to_plain(x) for x in (msg.tolist() if hasattr(msg, "tolist") else msg)]
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def _field(value, path: str):
    for part in path.split(".") if path else []:
        if isinstance(value, list):
            value = value[int(part)]
        elif isinstance(value, dict) and part in value:
            value = value[part]
        else:
            raise KeyError(f"no field '{part}' (fields: {list(value) if isinstance(value, dict) else '-'})")
    return value


def _yaml(value) -> str:
    import yaml
    return yaml.safe_dump(value, default_flow_style=None, sort_keys=False, width=120).rstrip()


def _node(name="ros2lite"):
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    return Node(f"{name}_{int(time.time() * 1e3) % 100000}")


def _topic_type(node, topic: str, timeout: float) -> str:
    import rclpy
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for name, types in node.get_topic_names_and_types():
            if name == topic:
                return types[0]
        rclpy.spin_once(node, timeout_sec=0.1)
    raise LookupError(f"topic '{topic}' not found within {timeout} s (is anything publishing it?)")


def _qos_for(node, topic):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    infos = node.get_publishers_info_by_topic(topic)
    durable = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    best = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT if best else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)


def topic_list(a) -> int:
    import rclpy
    node = _node()
    rclpy.spin_once(node, timeout_sec=1.0)
    for name, types in sorted(node.get_topic_names_and_types()):
        print(f"{name} [{', '.join(types)}]")
    return 0


def topic_echo(a) -> int:
    import rclpy
    node = _node()
    msgtype = _topic_type(node, a.topic, a.timeout)
    got = []
    node.create_subscription(_message_class(msgtype), a.topic, got.append, _qos_for(node, a.topic))
    count = 1 if a.once else a.count
    shown, t0 = 0, time.monotonic()
    while count is None or shown < count:
        rclpy.spin_once(node, timeout_sec=0.1)
        while got and (count is None or shown < count):
            print(_yaml(_field(to_plain(got.pop(0)), a.field)))
            print("---", flush=True)
            shown += 1
        if count is not None and time.monotonic() - t0 > a.timeout and shown == 0:
            print(f"ros2lite: error: no message on '{a.topic}' within {a.timeout} s", file=sys.stderr)
            return 1
    return 0


def topic_hz(a) -> int:
    import rclpy
    node = _node()
    msgtype = _topic_type(node, a.topic, a.timeout)
    stamps = []
    node.create_subscription(_message_class(msgtype), a.topic, lambda m: stamps.append(time.monotonic()),
                             _qos_for(node, a.topic))
    t0 = time.monotonic()
    while not stamps and time.monotonic() - t0 < a.timeout:   # matching the publisher takes a while
        rclpy.spin_once(node, timeout_sec=0.05)
    t0 = time.monotonic()
    while stamps and time.monotonic() - t0 < a.window:       # the window starts at the first message
        rclpy.spin_once(node, timeout_sec=0.05)
    if len(stamps) < 2:
        print(f"ros2lite: error: fewer than 2 messages on '{a.topic}' within {a.timeout} + {a.window} s",
              file=sys.stderr)
        return 1
    import numpy as np
    d = np.diff(stamps)
    print(f"average rate: {1.0 / d.mean():.3f} Hz  (min {d.min() * 1e3:.3f} ms, max {d.max() * 1e3:.3f} ms, "
          f"std {d.std() * 1e3:.3f} ms, {len(stamps)} messages, wall clock)")
    return 0


def _param_call(node, service_type, name, request, timeout=10.0):
    import rclpy
    client = node.create_client(service_type, name)
    if not client.wait_for_service(timeout_sec=timeout):
        raise LookupError(f"service '{name}' not available (is the node running?)")
    fut = client.call_async(request)
    t0 = time.monotonic()
    while not fut.done() and time.monotonic() - t0 < timeout:
        rclpy.spin_once(node, timeout_sec=0.05)
    if not fut.done():
        raise TimeoutError(f"no answer from '{name}' within {timeout} s")
    return fut.result()


def _value_of(v):
    from rcl_interfaces.msg import ParameterType as T
    return {T.PARAMETER_BOOL: v.bool_value, T.PARAMETER_INTEGER: v.integer_value,
            T.PARAMETER_DOUBLE: v.double_value, T.PARAMETER_STRING: v.string_value,
            T.PARAMETER_DOUBLE_ARRAY: list(v.double_array_value),
            T.PARAMETER_INTEGER_ARRAY: list(v.integer_array_value),
            T.PARAMETER_STRING_ARRAY: list(v.string_array_value),
            T.PARAMETER_BOOL_ARRAY: list(v.bool_array_value)}.get(v.type, None)


def _node_name(n: str) -> str:
    return n if n.startswith("/") else "/" + n


def param_list(a) -> int:
    from rcl_interfaces.srv import ListParameters
    node = _node()
    r = _param_call(node, ListParameters, f"{_node_name(a.node)}/list_parameters", ListParameters.Request())
    for name in sorted(r.result.names):
        print(name)
    return 0


def param_get(a) -> int:
    from rcl_interfaces.srv import GetParameters
    node = _node()
    r = _param_call(node, GetParameters, f"{_node_name(a.node)}/get_parameters", GetParameters.Request(names=[a.name]))
    value = _value_of(r.values[0]) if r.values else None
    if value is None:
        print(f"ros2lite: error: {a.node} has no parameter '{a.name}'", file=sys.stderr)
        return 1
    print(_yaml(value))
    return 0


def param_set(a) -> int:
    import yaml
    from rclpy.parameter import Parameter
    from rcl_interfaces.srv import SetParameters
    node = _node()
    value = yaml.safe_load(a.value)
    if isinstance(value, list) and value and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        value = [float(x) for x in value]
    try:
        p = Parameter(a.name, value=value).to_parameter_msg()
    except (TypeError, ValueError) as e:
        print(f"ros2lite: error: {a.value!r} is not a parameter value: {e}", file=sys.stderr)
        return 2
    r = _param_call(node, SetParameters, f"{_node_name(a.node)}/set_parameters", SetParameters.Request(parameters=[p]))
    res = r.results[0]
    if not res.successful:
        print(f"Setting parameter failed: {res.reason}", file=sys.stderr)
        return 1
    print("Set parameter successful")
    return 0


def bag_info(a) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    bag = Path(a.bag)
    if not bag.is_dir():
        print(f"ros2lite: error: {bag}: no such bag directory", file=sys.stderr)
        return 2
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        dur = (r.end_time - r.start_time) * 1e-9 if r.message_count else 0.0
        print(f"Files:      {', '.join(p.name for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))}")
        print(f"Duration:   {dur:.3f} s")
        print(f"Messages:   {r.message_count}")
        print("Topics:")
        for c in sorted(r.connections, key=lambda c: c.topic):
            print(f"  {c.topic} | {c.msgtype} | {c.msgcount} messages")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ros2lite", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="group", required=True)
    topic = sub.add_parser("topic", help="list, echo, hz").add_subparsers(dest="verb", required=True)
    topic.add_parser("list", help="topics and their types").set_defaults(fn=topic_list)
    e = topic.add_parser("echo", help="print messages as YAML")
    e.add_argument("topic")
    e.add_argument("--once", action="store_true", help="one message, then exit")
    e.add_argument("--count", type=int, default=None, help="this many messages, then exit")
    e.add_argument("--field", default="", help="a field path, e.g. position or header.stamp.sec")
    e.add_argument("--timeout", type=float, default=10.0, help="wait at most this long for the topic [s]")
    e.set_defaults(fn=topic_echo)
    h = topic.add_parser("hz", help="receive rate")
    h.add_argument("topic")
    h.add_argument("--window", type=float, default=3.0, help="measure over this long [s]")
    h.add_argument("--timeout", type=float, default=10.0, help="wait at most this long for the topic [s]")
    h.set_defaults(fn=topic_hz)
    param = sub.add_parser("param", help="list, get, set").add_subparsers(dest="verb", required=True)
    pl = param.add_parser("list")
    pl.add_argument("node")
    pl.set_defaults(fn=param_list)
    pg = param.add_parser("get")
    pg.add_argument("node")
    pg.add_argument("name")
    pg.set_defaults(fn=param_get)
    ps = param.add_parser("set")
    ps.add_argument("node")
    ps.add_argument("name")
    ps.add_argument("value", help="YAML: 0.02, true, [1.0, 2.0], text")
    ps.set_defaults(fn=param_set)
    bag = sub.add_parser("bag", help="info").add_subparsers(dest="verb", required=True)
    bi = bag.add_parser("info")
    bi.add_argument("bag")
    bi.set_defaults(fn=bag_info)
    return ap


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    try:
        return a.fn(a)
    except KeyboardInterrupt:
        return 0
    except (LookupError, TimeoutError, KeyError, ValueError) as e:
        print(f"ros2lite: error: {e}", file=sys.stderr)
        return 1
    finally:
        try:
            import rclpy
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001
            pass


if __name__ == "__main__":
    sys.exit(main())
