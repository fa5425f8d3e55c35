"""The brake law (in the plant) and the diagnostics window."""
import numpy as np
import pytest

from energy_safety_controller.controller import Telemetry
from energy_safety_controller.failsafe import Outcome, StatusWindow, brake_torque, holds
from energy_safety_controller.plant import LWRPlant

from conftest import URDF


def test_the_brake_stops_the_arm_with_decaying_kinetic_energy_in_the_plant(robot, rng):
    plant = LWRPlant(URDF, robot.joint_names, 1e-3, np.array([-0.7, -0.6, 0.0, 1.4, 0.0, -1.1, 0.0]))
    try:
        import pybullet as pb
        for j, v in zip(plant.joints, rng.uniform(-0.8, 0.8, 7) * robot.velocity_limit):
            pb.resetJointState(plant.robot, j, pb.getJointState(plant.robot, j)[0], v)
        s = plant.state()
        energies = []
        for _ in range(1000):
            M = plant.mass_matrix(s.q)
            b = plant.inverse_dynamics(s.q, s.qd, np.zeros(7))
            tau = brake_torque(M, b, s.qd, 10.0, plant.torque_limit)
            assert np.all(np.isfinite(tau)) and np.any(tau != 0)
            s = plant.step(tau)
            energies.append(0.5 * s.qd @ plant.mass_matrix(s.q) @ s.qd)
        energies = np.array(energies)
        assert np.all(np.diff(energies) <= 1e-9)              # never gains energy
        assert energies[-1] < 1e-6 * max(energies[0], 1e-3)    # e^(−2Kt): 2e-9 after 1 s
        assert np.max(np.abs(s.qd)) < 1e-3
    finally:
        plant.close()


def _tel(outcome, status="", conservative=False, enabled=True):
    return Telemetry(0.0, outcome=outcome, status=status, conservative=conservative, safety_enabled=enabled)


def test_diagnostics_report_the_worst_tick_since_the_last_report_with_counts():
    w = StatusWindow()
    for _ in range(98):
        w.add(_tel(Outcome.SOLVED))
    w.add(_tel(Outcome.RELAXED, "projected onto widened rows"))
    w.add(_tel(Outcome.SOLVED))
    level, msg, values = w.report()
    assert level == 1 and "1 of 100 ticks relaxed" in msg and "projected" in msg
    assert values["ticks_solved"] == "99" and values["ticks_relaxed"] == "1"
    w.add(_tel(Outcome.SOLVED))
    level, msg, _ = w.report()                 # a new window: the relaxed tick is not repeated
    assert level == 0 and "met" in msg
    w.add(_tel(Outcome.FALLBACK, "fallback brake: invalid QP data"))
    level, msg, values = w.report()
    assert level == 2 and values["total_relaxed"] == "1" and values["total_fallback"] == "1"


@pytest.mark.parametrize("kw,word", [({"enabled": False}, "OFF"), ({"conservative": True}, "conservative")])
def test_diagnostics_never_say_met_when_the_constraint_is_off_or_conservative(kw, word):
    w = StatusWindow()
    w.add(_tel(Outcome.SOLVED, **kw))
    level, msg, _ = w.report()
    assert level == 1 and word in msg and "met" not in msg


def test_yielding_is_reported_ok_and_apart_from_relaxed_which_warns():
    """A yielding tick (an obstacle's own approach exceeds E_limit, every row met) is not a
    fault: OK, named, counted apart; a relaxed tick in the same window dominates and WARNs."""
    w = StatusWindow()
    w.add(Telemetry(0.0, outcome=Outcome.YIELDING, status="yielding: 1 pairs where ..."))
    w.add(Telemetry(0.001, outcome=Outcome.SOLVED))
    level, msg, values = w.report()
    assert level == 0 and "1 of 2 ticks yielding" in msg and "not a fault" in msg
    assert values["ticks_yielding"] == "1" and values["ticks_relaxed"] == "0"
    w.add(Telemetry(0.002, outcome=Outcome.YIELDING, status="yielding: ..."))
    w.add(Telemetry(0.003, outcome=Outcome.RELAXED, status="rows relaxed: 'lwr_link_5/obstacle' 0.1 J"))
    w.add(Telemetry(0.004, outcome=Outcome.YIELDING, status="yielding: ..."))
    level, msg, values = w.report()
    assert level == 1 and "relaxed" in msg and "lwr_link_5" in msg
    assert values["total_yielding"] == "3" and values["total_relaxed"] == "1"


def test_a_command_is_held_within_max_hold_steps_and_its_own_allowance():
    assert [holds(a, 3) for a in range(4)] == [True, True, True, False]
    assert [holds(a, 3, 1) for a in range(4)] == [True, True, False, False]
    assert [holds(a, 3, 0) for a in range(4)] == [True, False, False, False]
    assert [holds(a, 1, 5) for a in range(3)] == [True, False, False]
