"""Real-time settings of the loop thread, under ros2_control's names (thread_priority,
cpu_affinity, lock_memory), and the interpreter's (GIL switch interval, garbage collector).

Each setter applies to the calling thread or process and returns None, or the one-line reason the
OS refused it: the loop warns once and runs on, as ros2_control_node does.
"""
from __future__ import annotations

import ctypes
import gc
import os
import sys

MCL_CURRENT, MCL_FUTURE = 1, 2


def set_thread_priority(priority: int) -> str | None:
    """SCHED_FIFO at `priority` for the calling thread (0: leave it SCHED_OTHER)."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))   # pid 0: this thread
    except (PermissionError, OSError) as e:
        return (f"thread_priority {priority}: SCHED_FIFO refused ({e.strerror or e}); the loop runs "
                "SCHED_OTHER (grant CAP_SYS_NICE or an rtprio limit, e.g. in /etc/security/limits.conf)")
    return None


def set_normal_priority() -> None:
    """Back to SCHED_OTHER for the calling thread (a long clean-up must not run at real-time priority)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass


def set_cpu_affinity(cpus) -> str | None:
    """Pin the calling thread to `cpus` (empty: any)."""
    cpus = set(int(c) for c in cpus)
    if not cpus:
        return None
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as e:
        return f"cpu_affinity {sorted(cpus)}: refused ({e.strerror or e}); the loop runs on any CPU"
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page faults from here on."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return (f"lock_memory: mlockall refused ({os.strerror(err)}); pages may fault in the loop "
                "(raise the memlock limit)")
    return None


def keep_collector_out(freeze: bool) -> None:
    """Move everything built so far out of the collector's reach and stop automatic collection;
    `collect_young()` then runs where a pause does no harm (the executor thread)."""
    if freeze:
        gc.collect()
        gc.freeze()
        gc.disable()


def collect_young() -> None:
    """The youngest generation only: short, and only when automatic collection is off."""
    if not gc.isenabled():
        gc.collect(0)


def set_switch_interval(seconds: float) -> float:
    """sys.setswitchinterval; returns the previous value."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    return old
