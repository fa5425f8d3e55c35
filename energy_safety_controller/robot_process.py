"""The robot's side of control_node: the plant, the SafetyController and their loop, with what the
inputs do to them; hosted in a thread of control_node or in a process of its own.

Why a process: CPython has one GIL per process. In a thread beside the ROS executor, every
callback's Python runs between the update's bytecodes and stretches it (make bench (h) measures
both hosts side by side). In its own process the loop has an interpreter to itself, and two
pipes carry what realtime_tools hands over between ros2_control's threads:
  in   inputs, validated by control_node, taken between two ticks (never mid-tick);
  out  every period, pickled in the loop's idle time after its write (real time: one by one;
       fast mode: FLUSH_PERIODS at once) and written without blocking: the loop never waits on
       its reader (what the pipe cannot take now waits in the loop's own buffer for the next period).
Frames are length-prefixed pickles. In: ("start", Config), ("obstacle", name, p, stamp),
("keypoints", kp, stamp), ("target", p, R), ("config", Config), ("stop",). Out:
("ready", info), ("settings", [refused]), ("periods", [pickled [Period, ...]]), ("counts", loop, tracks),
("warn", text), ("done", LoopStats.summary()), ("failed", text). The process ignores SIGINT/SIGTERM (control_node ends it with "stop") and ends
when its input pipe closes (control_node gone).
"""
from __future__ import annotations

import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import deque

import numpy as np

from . import realtime
from .params import CONTROLLER, SIM

_HEADER = struct.Struct("<I")
FLUSH_PERIODS = 10           # periods pickled before one write to the pipe
COLLECT_EVERY_PERIODS = 1000  # the young generation is collected this often (automatic collection is off)


class RobotSide:
    """The plant, the controller and the loop, and the inputs' effects on them (one place for both
    hosts). `cfg`: control_node's Config; `on_period(Period)`, `warn(text)`: the loop's outputs."""

    def __init__(self, cfg, on_period, warn, world=None, on_settings=None):
        # the core where the robot is (its own process, or the thread host), never in a ROS side that
        # only hosts a process: it unpickles records.py's Periods and loads no model, solver or plant
        from .control_loop import ControlLoop, SimulatedRobot  # noqa: PLC0415
        from .controller import SafetyController  # noqa: PLC0415
        from .plant import make_plant, move_person  # noqa: PLC0415 - pybullet prints a banner on import
        self._move_person = move_person
        self.cfg = cfg
        ctrl_cfg, self.sim_cfg = cfg.subset(CONTROLLER), cfg.subset(SIM)
        self.plant = make_plant(self.sim_cfg, ctrl_cfg)
        self.person = bool(cfg["human.keypoint_count"])
        self.person_built = bool(cfg["human.initial_keypoints_m"]) or not self.person
        self.on_settings = on_settings
        self.core = SafetyController(ctrl_cfg)
        self.robot = SimulatedRobot(self.plant, cfg["brake.gain_1_s"], cfg["limits.braking_acceleration_rad_s2"],
                                    link_contacts=self.person)
        self.warn = warn
        self.loop = ControlLoop(self.robot, self.core, cfg["sim.max_hold_steps"],
                                realtime=cfg["loop.mode"] == "realtime", on_period=on_period, warn=warn,
                                world=world, wake_spin_s=cfg["loop.wake_spin_s"])

    def info(self) -> dict:
        """What the ROS side needs to know of the robot: names, period, bodies, obstacles."""
        return {"joint_names": list(self.plant.joint_names), "dt": self.plant.dt,
                "links": [self.plant.link_names[i] for i in sorted(self.plant.link_names)],
                "obstacles": len(self.core.obstacles)}

    # -- inputs (taken by the loop between two ticks) ---------------------------------------------
    def apply(self, message) -> None:
        """One input message. One that cannot be applied is dropped with a warning (fail-safe: the
        controller keeps its last valid input); the loop goes on."""
        try:
            getattr(self, "_" + message[0])(*message[1:])
        except Exception as e:  # noqa: BLE001 - a bad input must not end the loop
            self.warn(f"input '{message[0]}' not applied ({type(e).__name__}: {e}); "
                      "fail-safe: the last valid input kept")

    def _obstacle(self, name, p, stamp):
        self.plant.move_obstacle(name, p)        # the world: the body is where it was seen
        why = self.core.set_obstacle(name, p, stamp)
        if why is not None:
            self.warn(f"{why} (fail-safe: last valid sample kept)")

    def _keypoints(self, kp, stamp):
        if not self.person_built and np.all(np.isfinite(kp)):   # the first complete frame builds the person
            from .plant import add_person  # noqa: PLC0415
            add_person(self.plant, self.sim_cfg, kp)
            self.person_built = True
        for why in self.core.set_keypoints(kp, stamp):
            self.warn(f"{why} (fail-safe: last valid sample kept)")
        if self.person_built:
            self._move_person(self.plant, self.sim_cfg, kp)

    def _target(self, p, R):
        why = self.core.set_target_pose(p, R)
        if why is not None:
            self.warn(f"{why} (fail-safe: the last valid target kept)")

    def _config(self, cfg):
        self.core.request_config(cfg.subset(CONTROLLER))          # applied at the start of the next tick
        self.robot.brake_gain_1_s, self.loop.max_hold_steps = cfg["brake.gain_1_s"], cfg["sim.max_hold_steps"]
        self.robot.braking_acceleration = np.asarray(cfg["limits.braking_acceleration_rad_s2"], float)

    def track_counts(self) -> dict:
        return {ob.name: dict(ob.counts) for ob in self.core.obstacles}

    # -- the loop -----------------------------------------------------------------------------------
    def run(self, stop) -> None:
        """The real-time settings (realtime mode), then the loop until its duration or `stop()`."""
        cfg = self.cfg
        if cfg["loop.mode"] == "realtime":
            warnings = [realtime.set_thread_priority(cfg["thread_priority"]),
                        realtime.set_cpu_affinity(cfg["cpu_affinity"]),
                        realtime.lock_memory() if cfg["lock_memory"] else None]
            realtime.set_switch_interval(cfg["loop.switch_interval_s"])
            realtime.keep_collector_out(cfg["loop.gc_freeze"])
            refused = [w for w in warnings if w]
            for w in refused:
                self.warn(w)
            if self.on_settings is not None:
                self.on_settings(refused)
        self.loop.run(cfg["loop.duration_s"] or None, stop=stop)


def loop_counts(stats) -> dict:
    """LoopStats' counters (what /diagnostics shows between two summaries)."""
    return {k: getattr(stats, k) for k in ("periods", "commanded", "held", "braked", "overruns", "missed_periods",
                                           "max_consecutive_misses", "dropped_late_answers", "update_faults")}


# -- frames over a pipe --------------------------------------------------------------------------------
class FrameWriter:
    """Length-prefixed pickles to a non-blocking fd; what the pipe cannot take now stays pending."""

    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.pending = bytearray()

    def send(self, obj, flush: bool = True) -> None:
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        self.pending += _HEADER.pack(len(data))
        self.pending += data
        if flush:
            self.flush()

    def flush(self, wait_s: float = 0.0) -> bool:
        """Write what the pipe takes (for up to `wait_s`); True when nothing is pending."""
        give_up = time.monotonic() + wait_s
        while self.pending:
            try:
                n = os.write(self.fd, self.pending)
            except BlockingIOError:
                if time.monotonic() >= give_up:
                    return False
                time.sleep(1e-3)
                continue
            except BrokenPipeError:
                self.pending.clear()
                return False
            del self.pending[:n]
        return True


class FrameReader:
    """Complete frames from a non-blocking fd; `eof` once the writer has closed it."""

    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.buf = bytearray()
        self.eof = False

    def read(self) -> list:
        while not self.eof:
            try:
                chunk = os.read(self.fd, 1 << 20)
            except BlockingIOError:
                break
            if not chunk:
                self.eof = True
            self.buf += chunk
        frames, at = [], 0
        while len(self.buf) - at >= _HEADER.size:
            (n,) = _HEADER.unpack_from(self.buf, at)
            if len(self.buf) - at - _HEADER.size < n:
                break
            frames.append(pickle.loads(self.buf[at + _HEADER.size:at + _HEADER.size + n]))
            at += _HEADER.size + n
        del self.buf[:at]
        return frames


# -- the hosts: what control_node sees of the robot side --------------------------------------------
MAX_BACKLOG = 200       # thread host: periods the drain may leave for later while the loop is busy


class ThreadHost:
    """The robot side in a thread of this process (sharing its GIL with the executor)."""

    kind = "thread"

    def __init__(self, cfg):
        self.ring: deque = deque()            # Periods, loop → executor
        self.warnings: deque = deque()        # texts, loop → executor
        self.settings_warnings: list[str] = []
        self.side = RobotSide(cfg, self.ring.append, self.warnings.append, on_settings=self.settings_warnings.extend)
        self.info = self.side.info()
        self.failed = None
        self.done = False
        self._stop = threading.Event()
        if cfg["loop.mode"] == "realtime" and cfg["thread_priority"] > 1:
            # the executor thread holds the GIL the loop needs: one step below the loop, so that a
            # process of ordinary priority cannot preempt it while it holds the GIL (the loop waiting)
            realtime.set_thread_priority(cfg["thread_priority"] - 1)
        self.thread = threading.Thread(target=self._run, name="control_loop", daemon=True)
        self.thread.start()

    def _run(self):
        try:
            self.side.run(self._stop.is_set)
        except Exception as e:  # noqa: BLE001 - reported by the node
            self.failed = f"{type(e).__name__}: {e}"
        finally:
            self.done = True

    def send(self, message) -> None:
        self.side.loop.inbox.append(lambda: self.side.apply(message))

    def take(self, everything: bool = False) -> list:
        """The periods appended since the last call, while the loop is not in a period (it and
        this thread share the GIL), up to MAX_BACKLOG left for later."""
        out, loop = [], self.side.loop
        while self.ring and (everything or not loop.busy or len(self.ring) > MAX_BACKLOG):
            out.append(self.ring.popleft())
        return out

    def counts(self) -> dict:
        return loop_counts(self.side.loop.stats)

    def track_counts(self) -> dict:
        return self.side.track_counts()

    def stop(self) -> dict:
        """End the loop at its next period; its LoopStats.summary()."""
        self._stop.set()
        self.thread.join(timeout=1.0)
        realtime.set_normal_priority()         # what follows (the log) is no real-time work
        return self.side.loop.stats.summary()

    def close(self) -> None:
        self.side.plant.close()


class ProcessHost:
    """The robot side in a process of its own (`serve`), over two pipes."""

    kind = "process"

    def __init__(self, cfg, ready_timeout_s: float = 120.0):
        to_robot, self._in = os.pipe()          # (read end for the robot, write end here)
        self._out, from_robot = os.pipe()
        self.proc = subprocess.Popen([sys.executable, "-m", "energy_safety_controller.robot_process",
                                      str(to_robot), str(from_robot), str(os.getpid())],
                                     pass_fds=(to_robot, from_robot), stdin=subprocess.DEVNULL)
        os.close(to_robot)
        os.close(from_robot)
        self.writer, self.reader = FrameWriter(self._in), FrameReader(self._out)
        self.warnings: deque = deque()
        self.settings_warnings: list[str] = []
        self._periods: list = []
        self._counts, self._tracks = {}, {}
        self.summary = None
        self.failed = None
        self.done = False
        self.writer.send(("start", cfg))
        self.info = None
        give_up = time.monotonic() + ready_timeout_s
        while self.info is None and not self.done:
            if time.monotonic() > give_up:
                self.proc.kill()
                raise RuntimeError(f"the robot's process did not start within {ready_timeout_s:.0f} s")
            self._read()
            time.sleep(5e-3)
        if self.info is None:
            raise RuntimeError(f"the robot's process failed at start: {self.failed}")

    def _read(self) -> None:
        self.writer.flush()
        for f in self.reader.read():
            kind = f[0]
            if kind == "periods":
                self._periods.extend(f[1])      # pickled lists of Periods, in order
            elif kind == "counts":
                self._counts, self._tracks = f[1], f[2]
            elif kind == "warn":
                self.warnings.append(f[1])
            elif kind == "settings":
                self.settings_warnings = list(f[1])
            elif kind == "ready":
                self.info = f[1]
            elif kind == "done":
                self.summary, self.done = f[1], True
            elif kind == "failed":
                self.failed, self.done = f[1], True
        if self.reader.eof and not self.done:
            try:
                code = self.proc.wait(timeout=1.0)    # its pipe closes a moment before it is reaped
            except subprocess.TimeoutExpired:
                code = None
            self.failed = f"the robot's process ended without a word (exit code {code})"
            self.done = True

    def send(self, message) -> None:
        self.writer.send(message)

    def take(self, everything: bool = False) -> list:
        self._read()
        out = unpickle_periods(self._periods)
        self._periods = []
        return out

    def counts(self) -> dict:
        return self._counts

    def track_counts(self) -> dict:
        return self._tracks

    def stop(self, timeout_s: float = 2.0) -> dict | None:
        """"stop", then its last periods and LoopStats.summary() (None if it did not answer)."""
        if not self.done:
            self.writer.send(("stop",))
        give_up = time.monotonic() + timeout_s
        while not self.done and time.monotonic() < give_up:
            self._read()
            time.sleep(1e-3)
        try:
            self.proc.wait(timeout=max(0.0, give_up - time.monotonic()) + 0.5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.summary

    def close(self) -> None:
        for fd in (self._in, self._out):
            try:
                os.close(fd)
            except OSError:
                pass


def _die_with_parent(parent_pid: int) -> None:
    """SIGKILL when control_node's process goes (prctl PR_SET_PDEATHSIG), or now if it has gone."""
    import ctypes  # noqa: PLC0415
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:
        os._exit(0)


def unpickle_periods(pickled: list[bytes]) -> list:
    """The Periods of a "periods" frame's pickled lists, in order."""
    return [p for b in pickled for p in pickle.loads(b)]


def make_host(cfg):
    return ProcessHost(cfg) if cfg["loop.host"] == "process" else ThreadHost(cfg)


class Outbox:
    """The robot process's periods, sent every FLUSH_PERIODS with the loop's counters, whatever
    their kind: a loop that only overruns still has its periods published (robot time on /clock).
    In real time each period is pickled as the loop hands it over (after its write), so that no
    period's idle time carries more than its own. `batched` (fast mode: no idle time to spread
    over) pickles the FLUSH_PERIODS periods as one list: one pickler's memo for all of them,
    fewer µs per period. A kept Period is not changed by later ticks: every array in it is its own
    (test_control_node holds a fast-mode run's torques and telemetry to the in-process run's)."""

    def __init__(self, writer: FrameWriter, side: RobotSide | None = None, batched: bool = False):
        self.writer, self.side, self.batched = writer, side, batched
        self.batch: list = []           # Periods (batched), else their pickles

    def add(self, p) -> None:
        self.batch.append(p if self.batched else pickle.dumps([p], protocol=pickle.HIGHEST_PROTOCOL))
        if len(self.batch) >= FLUSH_PERIODS:
            self.send()
            if self.side is not None and self.side.loop.stats.periods % COLLECT_EVERY_PERIODS < FLUSH_PERIODS:
                realtime.collect_young()

    def send(self) -> None:
        if self.batched:
            pickled = [pickle.dumps(self.batch, protocol=pickle.HIGHEST_PROTOCOL)] if self.batch else []
        else:
            pickled = list(self.batch)
        self.writer.send(("periods", pickled), flush=False)
        self.batch.clear()
        if self.side is not None:
            self.writer.send(("counts", loop_counts(self.side.loop.stats), self.side.track_counts()), flush=False)
        self.writer.flush()


# -- the robot's process -------------------------------------------------------------------------------
def serve(in_fd: int, out_fd: int, parent_pid: int) -> int:
    """The process: wait for ("start", cfg), build the robot side, run the loop, report the end."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # control_node ends it, with "stop"
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    reader, out = FrameReader(in_fd), FrameWriter(out_fd)
    cfg = None
    while cfg is None:
        for f in reader.read():
            if f[0] == "start":
                cfg = f[1]
        if reader.eof:
            return 0
        time.sleep(1e-3)
    stopping = []

    def take_inputs(_t):
        for f in reader.read():
            if f[0] == "stop":
                stopping.append(True)
            else:
                side.apply(f)
        if reader.eof:
            stopping.append(True)

    outbox = Outbox(out, batched=cfg["loop.mode"] == "fast")
    try:
        side = RobotSide(cfg, outbox.add, lambda text: out.send(("warn", text)), world=take_inputs,
                         on_settings=lambda texts: out.send(("settings", texts)))
        outbox.side = side
        out.send(("ready", side.info()))
        side.run(stop=lambda: bool(stopping))
        outbox.send()
        out.send(("done", side.loop.stats.summary()))
        code = 0
    except Exception as e:  # noqa: BLE001 - the ROS side reports it in one line
        why = f"{type(e).__name__}: {e}"
        try:
            outbox.send()    # the periods stepped before the fault: the plant log keeps every step
        except Exception as e2:  # noqa: BLE001 - the hand-over itself failed: say so with the fault
            why += f" (and its last periods were lost: {type(e2).__name__}: {e2})"
        out.send(("failed", why))
        code = 1
    out.flush(wait_s=5.0)
    return code


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])))
