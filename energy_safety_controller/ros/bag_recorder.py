"""bag_recorder: record topics to a rosbag2 bag (MCAP storage) with rosbags, raw CDR as received.

Each connection carries its message definition (from the Jazzy typestore) and the publishers'
offered QoS profiles, so `ros2 bag info/play` on a full install reads the bag. Topics that appear
later are picked up by a 0.2 s discovery poll. On SIGINT/SIGTERM what DDS has already delivered is
written before the bag is closed. It pauses 2 ms between callbacks, and each callback writes what
else its topic has queued: one wait set serves many messages (waking for each one cost 6 ms of CPU
per lockstep step, three quarters of it in building wait sets).
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
import importlib

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DRAIN_IDLE_S = 0.3   # stop: drain until a wait this long finds nothing ...
DRAIN_MAX_S = 5.0    # ... or at most this long
# between callbacks: messages gather meanwhile (depth 1000 per topic), and each wait set (three
# quarters of the recorder's CPU when it woke for every message) serves many; a callback takes
# what else its topic has queued
BATCH_PAUSE_S = 0.002


def get_message(msgtype: str):
    """'pkg/msg/Name' → the Python message class (rosidl_runtime_py is not on PyPI)."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _duration(d) -> QosTime:
    ns = d.nanoseconds
    if ns >= 0x7FFFFFFFFFFFFFFF:  # "infinite"
        return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def to_bag_qos(p) -> Qos:
    return Qos(QosHistory(int(p.history)), int(p.depth), QosReliability(int(p.reliability)),
               QosDurability(int(p.durability)), _duration(p.deadline), _duration(p.lifespan),
               QosLiveliness(int(p.liveliness)), _duration(p.liveliness_lease_duration),
               bool(p.avoid_ros_namespace_conventions))


class Recorder(Node):
    def __init__(self, output: Path, topics: list[str] | None):
        super().__init__("bag_recorder")
        self.wanted = set(topics) if topics else None
        self.writer = Writer(output, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections, self.subscribed, self.pending, self.counts = {}, {}, {}, {}
        self.subscriptions_by_topic = {}
        self.discovery = self.create_timer(0.2, self._discover)
        self._discover()

    def _discover(self):
        """Subscribe to each wanted topic as soon as it is in the graph, so that the first
        messages of a publisher that appears later are not lost; the connection (with the
        publishers' offered QoS) is created when the first publisher is seen."""
        for topic, types in self.get_topic_names_and_types():
            if self.wanted is not None and topic not in self.wanted:
                continue
            if self.wanted is None and topic == "/rosout":   # parameter events are kept: live tuning
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if topic not in self.subscribed:
                msgtype = types[0]
                durable = bool(infos) and all(
                    i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
                best_effort = bool(infos) and any(
                    i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
                qos = QoSProfile(depth=1000,
                                 reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)
                self.subscribed[topic] = msgtype
                self.pending[topic] = []
                self.subscriptions_by_topic[topic] = self.create_subscription(
                    get_message(msgtype), topic, lambda data, t=topic: self._receive(t, data), qos, raw=True)
            if topic not in self.connections and infos:
                offered = [to_bag_qos(i.qos_profile) for i in infos]
                self.connections[topic] = self.writer.add_connection(
                    topic, self.subscribed[topic], typestore=_TYPESTORE, offered_qos_profiles=offered)
                self.counts[topic] = 0
                for stamp, data in self.pending.pop(topic, []):
                    self._write(topic, stamp, data)
                self.get_logger().info(f"recording {topic} [{self.subscribed[topic]}]")

    def _receive(self, topic, data: bytes):
        """One message, then what else the topic has queued, in order, without a wait set each."""
        sub = self.subscriptions_by_topic[topic]
        for _ in range(1000):
            stamp = self.get_clock().now().nanoseconds
            if topic in self.connections:
                self._write(topic, stamp, data)
            else:  # a message before discovery has shown us its publisher: keep it for the connection
                self.pending[topic].append((stamp, data))
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return
            data = taken[0]

    def _write(self, topic, stamp, data: bytes):
        self.writer.write(self.connections[topic], stamp, data)
        self.counts[topic] += 1
        if self.counts[topic] == 1:   # what a user (or a test) waits for before acting on the run
            self.get_logger().info(f"first message on {topic} written")

    def drain(self, executor, idle_s: float, max_s: float) -> int:
        """Write what is already queued: spin until a wait of idle_s finds nothing ready (or max_s)."""
        def count():
            return sum(self.counts.values()) + sum(len(v) for v in self.pending.values())
        self.discovery.cancel()       # from here on only messages can be ready
        before = count()
        t0 = time.monotonic()
        while time.monotonic() - t0 < max_s:
            seen, t1 = count(), time.monotonic()
            executor.spin_once(timeout_sec=idle_s)   # returns at once while anything is ready
            if count() == seen and time.monotonic() - t1 >= 0.9 * idle_s:   # waited: queue empty
                break
        return count() - before

    def close(self):
        self.writer.close()


def main(argv=None):
    argv = remove_ros_args(sys.argv if argv is None else argv)
    ap = argparse.ArgumentParser(prog="bag_recorder", description=__doc__)
    ap.add_argument("--output", "-o", required=True, type=Path, help="bag directory (must not exist)")
    ap.add_argument("--topics", nargs="*", help="topics to record (default: all but /rosout)")
    a = ap.parse_args(argv[1:])
    if a.output.exists():
        ap.error(f"{a.output} exists; rosbag2 writes a new directory")
    # Own SIGINT/SIGTERM handling: on a stop request the messages DDS has already delivered are
    # still written (drained) before the bag is closed, so the tail of a run is not lost under load.
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stopping = []
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    node = None
    try:
        node = Recorder(a.output, a.topics)
        print(f"bag_recorder: recording to {a.output}", flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stopping and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            time.sleep(BATCH_PAUSE_S)
        drained = node.drain(executor, DRAIN_IDLE_S, DRAIN_MAX_S)
        print(f"bag_recorder: stop requested; {drained} queued messages written", flush=True)
    except ExternalShutdownException:
        pass
    except Exception as e:  # noqa: BLE001 - reported in one line
        print(f"bag_recorder: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.close()
            summary = ", ".join(f"{t}: {n}" for t, n in sorted(node.counts.items()))
            print(f"bag_recorder: wrote {a.output} ({summary})", flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
