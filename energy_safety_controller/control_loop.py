"""The control loop in the robot's own process: read → update → write, one period at a time.

As in ros2_control's `ros2_control_node` and the authors' Orocos deployment (the controller and the
FRI component in one deployer, a 1 ms periodic activity), the loop owns the robot interface and
the SafetyController; inputs from other threads reach it only between two ticks.

`RobotInterface` is the robot's boundary: `read()` gives the state, `write(τ)` applies τ and the
robot takes its step; `brake(state)` is the robot side's brake law; `keeps_limits(state, τ)`
whether τ, held one more step from `state`, keeps every joint within the one-step bounds the QP
gives its answers. `SimulatedRobot` puts the PyBullet plant behind it; an FRI driver would
implement the same four calls. What the robot cannot know, the obstacles, the controller checks:
`meets_energy_rows(t, q, q̇, τ)`, the rows of the state a held τ would be applied at.

Modes:
  realtime  absolute deadlines on the monotonic clock (`time.sleep` to `wake_spin_s` before the
            deadline, Python 3.11's clock_nanosleep on an absolute deadline, then polling the
            clock to it: the CPU is awake when the period starts). The robot does not wait:
            the clock starts after the first update (its solvers' set-up); from then on, when an
            update finishes after its period, every period that passed without a fresh
            answer is stepped with the held torque for at most `max_hold_steps`, and only while
            it keeps the joints within their one-step bounds and meets the energy rows of the
            state it is held at (an answer that rode its row would carry S over E_limit as
            the distance closes); then the brake law
            (failsafe.brake_torque, as the sim's watchdog); the late answer is stale and
            dropped, and the loop skips ahead to the next period with time left for an update
            (the periods these steps themselves take are stepped too; never catching up in bursts).
            Each overrun is counted and warned about in ros2_control's words.
  fast      no sleeping: as fast as the tick and the step allow, deterministic.
"""
from __future__ import annotations

import itertools
import math
import time
from collections import deque

import numpy as np

from .failsafe import brake_torque, holds
from .qp import joint_acceleration_bounds, joint_bounds_met
from .records import LoopStats, Period  # the loop's records, defined where they pickle lightly

MIN_SLEEP_FRACTION = 0.1   # of the period: the least a period with time left sleeps when it spins
UPDATE_SAMPLES = 100      # the recent updates a catch-up expects the next one from


def keeps_joint_limits(plant, state, tau, braking_acceleration) -> bool:
    """Whether τ (clipped as the plant clips it), applied for one step from `state`, keeps every
    joint within the one-step bounds the QP gives its own answers (qp.joint_acceleration_bounds:
    velocity and position at k+1, and room to brake), on the plant's model. A stale command
    answered another state: held where this is true, else the brake law. Tolerances: the QP's
    verification's (qp.joint_bounds_met)."""
    tau = np.clip(np.asarray(tau, float), -plant.torque_limit, plant.torque_limit)
    b = plant.inverse_dynamics(state.q, state.qd, np.zeros(len(state.q)))
    lower, upper = joint_acceleration_bounds(state.q, state.qd, plant.dt, plant.position_lower,
                                             plant.position_upper, plant.velocity_limit, braking_acceleration)
    return joint_bounds_met(plant.mass_matrix(state.q), b, lower, upper, plant.torque_limit, tau)


class SimulatedRobot:
    """The PyBullet plant (plant.LWRPlant) behind the read/write boundary. `read()` also takes a
    copy of the contact forces per (body, robot link) when `link_contacts` is on (the plant's
    judge needs them; a real robot has no such sensor)."""

    def __init__(self, plant, brake_gain_1_s: float, braking_acceleration, link_contacts: bool = False):
        self.plant, self.brake_gain_1_s = plant, brake_gain_1_s
        self.braking_acceleration = np.asarray(braking_acceleration, float)
        self.period_s = plant.dt
        self.link_contacts = link_contacts

    def read(self):
        return self._with_contacts(self.plant.state())

    def _with_contacts(self, s):
        if self.link_contacts:
            s.link_contacts = {k: v.copy() for k, v in self.plant.link_contacts.items()}
        return s

    def write(self, tau):
        return self._with_contacts(self.plant.step(tau))

    def brake(self, state) -> np.ndarray:
        """The brake law on the plant's own model (gravity and Coriolis from its inverse dynamics)."""
        b = self.plant.inverse_dynamics(state.q, state.qd, np.zeros(len(state.q)))
        return brake_torque(self.plant.mass_matrix(state.q), b, state.qd, self.brake_gain_1_s,
                            self.plant.torque_limit)

    def keeps_limits(self, state, tau) -> bool:
        return keeps_joint_limits(self.plant, state, tau, self.braking_acceleration)


class ControlLoop:
    """read → update → write for a SafetyController against a RobotInterface (module doc).

    `inbox`: callables f() handed over by other threads (an obstacle sample, a keypoint frame, a
    target pose, a new configuration), each already validated there; deque appends and pops are
    atomic, so the loop drains them between two ticks and never waits on a lock. `world(t)`, if
    given, runs once per period before its update (a simulated world: the obstacles' motion).
    Both run after the previous period's write, in its idle time: what they cost is not taken
    from the next update's period. `on_period(Period)` sees every step (a plant log, a
    ring buffer for the publishers). `warn(text)` gets the overrun warnings (throttled to 1/s)."""

    def __init__(self, robot, controller, max_hold_steps: int, realtime: bool = True,
                 clock=time.monotonic, sleep=time.sleep, world=None, on_period=None, warn=print,
                 wake_spin_s: float = 0.0):
        if max_hold_steps < 0:
            raise ValueError(f"max_hold_steps must be >= 0, got {max_hold_steps}")
        if not wake_spin_s >= 0.0:
            raise ValueError(f"wake_spin_s must be >= 0 s, got {wake_spin_s}")
        self.wake_spin_s = float(wake_spin_s)
        self.robot, self.controller = robot, controller
        self.period_s = robot.period_s
        self.max_hold_steps, self.realtime = int(max_hold_steps), realtime
        self.clock, self.sleep, self.world, self.on_period, self.warn = clock, sleep, world, on_period, warn
        self.inbox: deque = deque()
        self.stats = LoopStats()
        self.stall = None            # tests: stall(period) runs inside update (an injected overrun)
        self._held = None            # the last applied answer and the periods since its state
        self._age = 0
        self._misses = 0
        self._last_warn = -math.inf
        self._wake = math.nan
        self.busy = False            # between wake-up and write: other threads keep off the GIL
    def run(self, duration_s: float | None = None, stop=None) -> LoopStats:
        """Periods until the robot's time reaches `duration_s` or `stop()` is true."""
        state = self.robot.read()
        self.stats.started_s = self.clock()
        t_end = math.inf if duration_s is None else state.t_s + duration_s - 0.5 * self.period_s
        if self.realtime and self.stats.periods == 0 and state.t_s < t_end:
            # start-up: the first update builds the solvers' workspaces (tens of ms); the robot's
            # clock starts when it has its first answer, as a controller is activated, then runs
            self._take_inputs(state.t_s)
            tau, tel, exec_s = self._update(state)
            self.stats.exec_s.append(exec_s)
            state = self._answer(state, tau, tel, exec_s)
            deadline = self.clock() + self.period_s
        else:
            deadline = self.clock()
        while state.t_s < t_end and not (stop and stop()):
            self._take_inputs(state.t_s)     # idle time: before the deadline, not in the period's budget
            if self.realtime:
                now = self._wait(deadline)
                self.stats.wakeups_s.append(now)
                self.stats.lateness_s.append(now - deadline)
                self._wake = now
            self.busy = True
            state, deadline = self._period(state, deadline)
            self.busy = False
        self.stats.ended_s = self.clock()
        return self.stats

    def _wait(self, deadline):
        """Sleep to `wake_spin_s` before `deadline`, then poll the clock to it; the clock on
        waking. The loop sleeps at least MIN_SLEEP_FRACTION of every period it has time left in
        (else a slow update plus the spin would keep a SCHED_FIFO thread busy past the kernel's
        95 %, and it is throttled for milliseconds)."""
        now = self.clock()
        left = deadline - now
        if left <= 0.0:
            return now
        spin = min(self.wake_spin_s, left - MIN_SLEEP_FRACTION * self.period_s)
        if spin <= 0.0:
            self.sleep(left)
            return self.clock()
        self.sleep(left - spin)
        while (now := self.clock()) < deadline:
            pass
        return now

    def _take_inputs(self, t_s) -> None:
        """The inputs handed over since the last period, then the world at `t_s`, for the next
        update: after the write, in the time left before the next deadline."""
        while self.inbox:
            self.inbox.popleft()()
        if self.world is not None:
            self.world(t_s)

    def _update(self, state):
        t0 = self.clock()
        try:
            tau, tel = self.controller.compute(state.t_s, state.q, state.qd, state.tau_applied)
        except Exception as e:  # noqa: BLE001 - fail-safe: this period brakes, the loop goes on
            self.stats.update_faults += 1
            self.warn(f"update() failed at t = {state.t_s:.3f} s ({type(e).__name__}: {e}); braking this period")
            tau, tel = self.robot.brake(state), None
        if self.stall is not None:
            self.stall(self.stats.periods)
        return tau, tel, self.clock() - t0

    def _period(self, state, deadline):
        """One period from `state` (read at `deadline`): the next state and the next deadline."""
        tau, tel, exec_s = self._update(state)
        self.stats.exec_s.append(exec_s)
        late = self.realtime and self.clock() > deadline + self.period_s
        if not late:
            self._misses = 0
            return self._answer(state, tau, tel, exec_s), deadline + self.period_s
        # overrun: the periods since `deadline` passed without a fresh answer; the robot applied
        # what it had. The answer is for a state that is gone: dropped. Skip to the next period.
        state, steps = self._catch_up(state, deadline, max(2, math.ceil((self.clock() - deadline) / self.period_s)))
        self.stats.overruns += 1
        self.stats.missed_periods += steps - 1
        self.stats.dropped_late_answers += 1
        self._misses += steps - 1
        self.stats.max_consecutive_misses = max(self.stats.max_consecutive_misses, self._misses)
        now = self.clock()
        if now - self._last_warn >= 1.0:
            self._last_warn = now
            self.warn(f"Overrun detected! The control loop took {exec_s * 1e3:.3f} ms, the period is "
                      f"{self.period_s * 1e3:.3f} ms; missed cycles: {steps - 1}")
        return state, deadline + steps * self.period_s

    def _catch_up(self, state, deadline, steps):
        """Step the `steps` periods from `deadline` that had no fresh answer (held, then braked). Those
        steps take time of their own here (the simulated robot is stepped in this thread): a period
        that begins meanwhile, with too little of it left for an update (the recent updates' 90th
        percentile), gets no answer either and is stepped too, so that the next update starts
        early enough in its period to meet it; a period is never stepped before it begins (robot
        time never runs ahead of the clock). While a round does not gain on the clock (a step
        costing a period or more), the rest is left as lateness. The state after them, and how
        many periods in all."""
        period, begun_before = self.period_s, math.inf
        done = 0
        while True:
            for _ in range(steps - done):
                self._age += 1
                if self._held is not None and self._holds(state):
                    state = self._write(state, self._held, "held")
                else:
                    self._held = None          # braked once: not held again
                    state = self._write(state, self.robot.brake(state), "braked")
            done = steps
            begun_s = self.clock() - (deadline + steps * period)   # into the next period (≤ 0: not begun)
            if begun_s <= 0.0 or begun_s + self._expected_update_s() <= period or begun_s >= begun_before:
                return state, steps
            begun_before = begun_s
            steps = max(steps + 1, math.floor((self.clock() - deadline) / period))

    def _expected_update_s(self) -> float:
        """The 90th percentile of the last UPDATE_SAMPLES updates' run times."""
        recent = sorted(itertools.islice(reversed(self.stats.exec_s), UPDATE_SAMPLES))
        return recent[int(0.9 * (len(recent) - 1))] if recent else 0.0

    def _holds(self, state) -> bool:
        """The robot holds the last answer one more step while it is young enough
        (failsafe.holds), keeps the joints within their one-step bounds (robot.keeps_limits) and
        meets the energy rows of the state it is held at (controller.meets_energy_rows)."""
        return (holds(self._age, self.max_hold_steps) and self.robot.keeps_limits(state, self._held)
                and self.controller.meets_energy_rows(state.t_s, state.q, state.qd, self._held))

    def _answer(self, state, tau, tel, exec_s):
        """Apply an update's answer in its own period (held from here on); an update that failed
        (no telemetry) gave the brake: applied, nothing to hold."""
        self._held, self._age = (tau, 0) if tel is not None else (None, 0)
        return self._write(state, tau, "commanded" if tel is not None else "braked", tel, exec_s)

    def _write(self, state, tau, kind, tel=None, exec_s=math.nan):
        self.stats.periods += 1
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        if self.on_period is None:
            return self.robot.write(tau)
        lateness = self.stats.lateness_s[-1] if (self.realtime and self.stats.lateness_s) else math.nan
        p = Period(state.t_s, state.q, state.qd, np.asarray(tau, float), kind,
                   tau_applied=state.tau_applied, contact_force_N=state.contact_force_N,
                   link_contacts=getattr(state, "link_contacts", None),
                   telemetry=tel, exec_s=exec_s, lateness_s=lateness)
        nxt = self.robot.write(tau)
        if kind == "commanded" and self.realtime:
            p.cycle_s = self.clock() - self._wake
        self.on_period(p)
        return nxt
