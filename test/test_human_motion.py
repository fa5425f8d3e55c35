"""The scripted person: a rigid skeleton, the walk's speed profile, the reach, and velocities that
are the keypoints' time derivative."""
import numpy as np
import pytest

from energy_safety_controller.human_motion import ARM, KEYPOINTS, SHOULDER_HALF_WIDTH, ScriptedPerson, skeleton_params
from energy_safety_controller.params import HUMAN, Config

K = {name: i for i, name in enumerate(KEYPOINTS)}
SCRIPTS = {"default": {},
           "standing": {"script.start_m": [0.3, 0.4], "script.stand_m": [0.3, 0.4]},
           "slow_diagonal": {"script.start_m": [-1.0, 2.0], "script.stand_m": [0.4, 0.5],
                             "script.walk_speed_m_s": 0.4, "script.reach_target_m": [0.1, 0.3, 0.9]}}


def person(name) -> ScriptedPerson:
    return ScriptedPerson(Config(HUMAN, {**skeleton_params(), **SCRIPTS[name]}))


def times(p, n=4000):
    return np.linspace(0.0, p.t_gone + 1.0, n)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_the_skeleton_is_rigid_at_every_time(name):
    p = person(name)
    for t in times(p, 1500):
        kp = p.keypoints(t)
        assert kp.shape == (len(KEYPOINTS), 3) and np.all(np.isfinite(kp))
        assert np.linalg.norm(kp[K["r_shoulder"]] - kp[K["l_shoulder"]]) == pytest.approx(2 * SHOULDER_HALF_WIDTH, abs=1e-12)
        for side in "rl":
            chain = [kp[K[f"{side}_{j}"]] for j in ("shoulder", "elbow", "wrist", "hand")]
            lengths = [np.linalg.norm(b - a) for a, b in zip(chain, chain[1:])]
            assert lengths == pytest.approx(list(ARM), abs=1e-12), (t, side)
        # the torso stays upright over the pelvis
        assert np.allclose(kp[K["neck"]][:2], kp[K["pelvis"]][:2], atol=0.0)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_the_walk_starts_and_ends_at_rest_and_never_exceeds_the_walking_speed(name):
    p = person(name)
    start, stand = np.array(SCRIPTS[name].get("script.start_m", p.start)), np.array(p.stand)
    ts = times(p)
    pelvis = np.array([p.keypoints(t)[K["pelvis"], :2] for t in ts])
    assert np.allclose(pelvis[ts < p.t_start], start, atol=1e-12)
    assert np.allclose(pelvis[(ts >= p.t_arrive) & (ts <= p.t_lowered)], stand, atol=1e-12)
    assert np.allclose(pelvis[ts >= p.t_gone], start, atol=1e-12)
    speed = np.linalg.norm(np.diff(pelvis, axis=0), axis=1) / np.diff(ts)
    assert np.max(speed) <= p.speed * (1 + 1e-9)


def test_at_full_reach_the_right_arm_points_at_the_target_and_the_left_hangs():
    p = person("slow_diagonal")
    target = np.array(SCRIPTS["slow_diagonal"]["script.reach_target_m"])
    for t in np.linspace(p.t_reached, p.t_lower, 7):
        kp = p.keypoints(t)
        toward = target - kp[K["r_shoulder"]]
        arm = kp[K["r_hand"]] - kp[K["r_shoulder"]]
        assert arm / np.linalg.norm(arm) == pytest.approx(toward / np.linalg.norm(toward), abs=1e-12)
        hang = kp[K["l_hand"]] - kp[K["l_shoulder"]]
        assert hang == pytest.approx([0.0, 0.0, -sum(ARM)], abs=1e-12)
    # hanging before the arrival and after the arm is lowered
    for t in (p.t_arrive - 0.01, p.t_lowered + 0.01):
        kp = p.keypoints(t)
        assert kp[K["r_hand"]] - kp[K["r_shoulder"]] == pytest.approx([0.0, 0.0, -sum(ARM)], abs=1e-12)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_velocities_are_the_time_derivative_of_the_keypoints(name):
    p = person(name)
    ts = times(p, 20001)
    kp = np.array([p.keypoints(t) for t in ts])
    # a second-order difference on a 100x coarser step than velocities' own, away from the
    # profile's switching instants (its acceleration jumps there)
    switches = np.array([p.t_start, p.t_arrive, p.t_reached, p.t_lower, p.t_lowered, p.t_gone])
    dt = ts[1] - ts[0]
    for i in range(1, len(ts) - 1, 37):
        if np.min(np.abs(switches - ts[i])) < 3 * dt:
            continue
        fd = (kp[i + 1] - kp[i - 1]) / (2 * dt)
        assert np.allclose(p.velocities(ts[i]), fd, atol=2e-3), ts[i]
    assert np.all(p.velocities(0.5 * p.t_start) == 0.0)          # at rest before the walk
