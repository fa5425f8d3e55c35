"""Obstacle tracks: bounded, filtered velocity; rejection, staleness, re-acquisition and margins."""
import math

import numpy as np
import pytest

from energy_safety_controller.qp import load_kernels
from energy_safety_controller.tracks import (ObstacleBounds, ObstacleTrack, TrackEstimates, TrackSet, TrackState,
                                             estimate_margins, estimate_tracks)

HUMAN = ObstacleBounds(max_speed_m_s=2.0, max_acceleration_m_s2=10.0)


def track(bounds=HUMAN, timeout=0.5, prior=None):
    return ObstacleTrack("person", 0.1, bounds, timeout, prior)


def test_constant_velocity_is_estimated_exactly_and_extrapolated():
    t = track()
    for k in range(5):
        assert t.update([0.01 * k, 0.0, 0.0], 0.01 * k) is None
    e = t.estimate(0.05)
    assert e.state is TrackState.TRACKING and not e.bounds_broken
    assert np.allclose(e.velocity, [1.0, 0, 0])
    assert np.allclose(e.position, [0.05, 0, 0])


def test_non_finite_sample_is_rejected_with_a_reason_and_the_track_kept():
    t = track()
    t.update([0.0, 0.0, 0.0], 0.0)
    t.update([0.01, 0.0, 0.0], 0.01)
    why = t.update([math.nan, 0.0, 0.0], 0.02)
    assert why is not None and "non-finite" in why
    assert t.counts["rejected_nonfinite"] == 1
    assert np.allclose(t.position, [0.01, 0, 0]) and np.allclose(t.velocity, [1.0, 0, 0])
    assert t.update([0.0, 0.0, 0.0], math.inf) is not None


def test_a_stale_obstacle_is_held_where_last_seen_not_extrapolated():
    t = track()
    t.update([0.0, 0.0, 0.0], 0.0)
    t.update([0.015, 0.0, 0.0], 0.01)       # walking away at 1.5 m/s
    e = t.estimate(60.0)
    assert e.state is TrackState.STALE
    assert np.allclose(e.position, [0.015, 0, 0])   # not 90 m away
    assert t.estimate(0.5).state is TrackState.TRACKING
    assert t.estimate(0.52).state is TrackState.STALE


def test_unseen_without_prior_and_prior_is_not_a_measurement():
    assert track().estimate(0.0).state is TrackState.UNSEEN
    t = track(prior=[1.0, 0.0, 0.0])
    assert t.estimate(0.0).state is TrackState.UNSEEN
    t.start(0.0)
    e = t.estimate(0.0)
    assert e.state is TrackState.TRACKING and np.allclose(e.position, [1, 0, 0])
    assert e.speed_margin_m_s == 2.0            # velocity unknown: the bound
    t.update([0.6, 0.0, 0.0], 0.0)              # first real sample, 0.4 m off the prior, same stamp
    assert np.allclose(t.velocity, 0.0) and not t.velocity_known and not t.bounds_broken
    t.update([0.6, 0.0, 0.0], 0.01)
    assert np.allclose(t.velocity, 0.0) and t.velocity_known    # no 40 m/s spike


def test_a_jump_beyond_the_speed_bound_is_a_reacquisition_with_worst_case_velocity():
    t = track()
    t.update([0.0, 0.0, 0.0], 0.0)
    t.update([0.01, 0.0, 0.0], 0.01)
    t.update([0.5, 0.0, 0.0], 0.02)             # 49 m/s: a tracker glitch
    assert t.counts["reacquisitions"] == 1
    e = t.estimate(0.021)
    assert e.bounds_broken and np.allclose(e.position, [0.5, 0, 0])
    assert np.allclose(e.velocity, 0.0) and e.speed_margin_m_s == pytest.approx(2.0)
    t.update([0.51, 0.0, 0.0], 0.03)
    assert t.estimate(0.03).bounds_broken          # one consistent sample: not yet confirmed
    t.update([0.52, 0.0, 0.0], 0.04)
    assert not t.estimate(0.04).bounds_broken


def test_acceleration_beyond_the_bound_is_slew_limited_and_flagged():
    t = track()
    t.update([0.0, 0.0, 0.0], 0.0)
    t.update([0.0, 0.0, 0.0], 0.01)             # at rest
    t.update([0.015, 0.0, 0.0], 0.02)           # 1.5 m/s within 10 ms: 150 m/s²
    assert t.counts["acceleration_limited"] == 1
    assert np.linalg.norm(t.velocity) == pytest.approx(10.0 * 0.01)
    e = t.estimate(0.02)
    assert e.bounds_broken and e.speed_margin_m_s >= 1.5 - 0.1 - 1e-9


def test_stamps_going_back_are_dropped_and_a_large_step_back_is_a_restart():
    t = track()
    t.update([0.0, 0.0, 0.0], 5.0)
    t.update([0.01, 0.0, 0.0], 5.01)
    why = t.update([3.0, 0.0, 0.0], 5.005)
    assert why is not None and t.counts["dropped_out_of_order"] == 1
    assert t.update([0.01, 0.0, 0.0], 5.01) is not None           # duplicate stamp
    assert t.update([2.0, 0.0, 0.0], 0.0) is None                  # source restarted at t = 0
    assert t.counts["source_restarts"] == 1 and np.allclose(t.position, [2, 0, 0])
    assert t.estimate(0.0).bounds_broken


def test_a_static_obstacle_has_no_margins_and_any_motion_is_a_jump():
    t = track(bounds=ObstacleBounds(0.0, 0.0))
    t.update([0.5, 0.0, 0.25], 0.0)
    e = t.estimate(0.3)
    assert e.speed_margin_m_s == 0.0 and e.position_margin_m == 0.0
    assert t.estimate(100.0).state is TrackState.TRACKING     # where it was is where it is
    t.update([0.5, 0.0, 0.25], 0.01)
    assert t.counts["reacquisitions"] == 0
    t.update([0.5, 0.001, 0.25], 0.02)
    assert t.counts["reacquisitions"] == 1


def _smooth_motion(rng, v_h, a_h):
    """A random motion with |v| ≤ v_h and |a| ≤ a_h (piecewise-constant acceleration, 1 ms)."""
    dt, n = 1e-3, 1500
    p, v = np.zeros(3), rng.uniform(-1, 1, 3)
    v *= rng.uniform(0, v_h) / np.linalg.norm(v)
    P, V = [], []
    acc = np.zeros(3)
    for k in range(n):
        if k % 50 == 0:
            acc = rng.normal(size=3)
            acc *= rng.uniform(0, a_h) / np.linalg.norm(acc)
        v_new = v + acc * dt
        if np.linalg.norm(v_new) > v_h:
            v_new = v                      # stay within the speed bound (acceleration 0)
        p = p + 0.5 * (v + v_new) * dt     # exact for constant acceleration
        v = v_new
        P.append(p.copy())
        V.append(v.copy())
    return np.array(P), np.array(V), dt


@pytest.mark.parametrize("rate_hz", [1000.0, 100.0, 30.0])
def test_margins_cover_every_motion_within_the_bounds(rng, rate_hz):
    """|p_true − p̂| ≤ δp and |v_true − v̂| ≤ δv at every query time, over random bounded motions."""
    worst_p = worst_v = 0.0
    for _ in range(20):
        P, V, dt = _smooth_motion(rng, 2.0, 10.0)
        t = track(timeout=1.0)
        every = int(round(1.0 / (rate_hz * dt)))
        for k in range(len(P)):
            if k % every == 0:
                assert t.update(P[k], k * dt) is None
            e = t.estimate(k * dt + dt)       # one tick ahead, as the controller asks
            if k + 1 < len(P) and e.state is TrackState.TRACKING and t.velocity_known:
                assert not e.bounds_broken
                ep = np.linalg.norm(P[k + 1] - e.position)
                ev = np.linalg.norm(V[k + 1] - e.velocity)
                assert ep <= e.position_margin_m + 1e-12, (ep, e.position_margin_m)
                assert ev <= e.speed_margin_m_s + 1e-12, (ev, e.speed_margin_m_s)
                worst_p = max(worst_p, ep / max(e.position_margin_m, 1e-15))
                worst_v = max(worst_v, ev / max(e.speed_margin_m_s, 1e-15))
    print(f"{rate_hz} Hz: worst |Δp|/δp = {worst_p:.3f}, |Δv|/δv = {worst_v:.3f}")
    assert worst_v > 0.05                     # the margins are not vacuous


def test_margin_formula():
    b = ObstacleBounds(2.0, 10.0)
    dv, dp = estimate_margins(b, 0.01, 0.005, True, 1.0)
    assert dv == pytest.approx(10.0 * (0.005 + 0.005))
    assert dp == pytest.approx(10.0 * (0.5 * 0.01 * 0.005 + 0.5 * 0.005 ** 2))
    assert estimate_margins(b, 0.01, 0.2, False, 0.0) == (2.0, pytest.approx(0.4))
    assert estimate_margins(b, 0.01, 10.0, True, 1.0)[0] == 3.0   # capped: v_h + |v̂|


def test_new_bounds_apply_to_the_next_estimate():
    """A live bounds change (a parameter update) reaches the margins at once: the track's
    per-sample values are recomputed, so its estimate equals that of a track that always had them."""
    samples = [([0.0, 0.0, 0.0], 0.0), ([0.01, 0.0, 0.0], 0.01), ([0.02, 0.0, 0.0], 0.02)]   # 1 m/s
    slow = ObstacleBounds(1.5, 5.0)
    changed, fresh = track(), track(bounds=slow)
    for p, s in samples:
        changed.update(p, s)
        fresh.update(p, s)
    before = changed.estimate(0.022)
    changed.bounds = slow
    for t_s in (0.022, 0.03, 0.05):
        a, b = changed.estimate(t_s), fresh.estimate(t_s)
        assert (a.speed_margin_m_s, a.position_margin_m, a.speed_margin_interval_m_s) == \
            (b.speed_margin_m_s, b.position_margin_m, b.speed_margin_interval_m_s)
    assert changed.estimate(0.022).speed_margin_interval_m_s < before.speed_margin_interval_m_s


def _same_estimate(a, b):
    """Two TrackEstimates equal field by field, bit for bit."""
    assert a.state is b.state and a.bounds_broken == b.bounds_broken
    assert (a.position is None) == (b.position is None)
    close = np.array_equal
    if a.position is not None:
        assert close(a.position, b.position), (a, b)
    assert close(a.velocity, b.velocity)
    for f in ("speed_margin_m_s", "position_margin_m", "age_s", "speed_margin_interval_m_s"):
        assert close(getattr(a, f), getattr(b, f)), (f, a, b)


@pytest.mark.parametrize("kernels", ["python", "compiled"])
def test_every_track_at_once_equals_each_track_alone(kernels):
    """TrackSet.estimate (the tick's one call, python reference and compiled kernel) against each
    ObstacleTrack.estimate, bit for bit, over seeded random histories of 12 tracks: priors and
    none, a static one, smooth motion, jumps (re-acquisitions), acceleration limiting, NaN, stamps
    going back, silences past the timeout (stale), and bounds and timeouts changed on the way, once
    while every track is silent (the change alone must restack)."""
    rng = np.random.default_rng(11)
    kernel = load_kernels(kernels).estimate_tracks
    tracks = [ObstacleTrack(f"t{k}", 0.1, ObstacleBounds(0.0, 0.0) if k == 0 else HUMAN, 0.2,
                            prior=rng.normal(size=3) if k % 3 == 1 else None) for k in range(12)]
    tracks[0].update(np.zeros(3), 0.0)
    tset = TrackSet(tracks)
    for tr in tracks:
        tr.start(0.0)
    p = rng.normal(size=(12, 3))
    seen_states = set()
    for k in range(1, 3000):
        t = k * 1e-3
        for i, tr in enumerate(tracks[1:], 1):
            if i == 11 or rng.random() > 0.05 or (0.8 < t < 1.2 and i % 2) or 2.0 < t < 2.6:   # 11: never seen
                continue
            step = rng.normal(size=3) * (0.5 if rng.random() < 0.03 else 0.01)          # now and then a jump
            p[i] = p[i] + step
            sample = np.full(3, np.nan) if rng.random() < 0.02 else p[i]
            tr.update(sample, t - (0.3 if rng.random() < 0.01 else 0.0))              # now and then a stamp back
        if k % 700 == 0 and not 2.0 < t < 2.6:
            tracks[k % 11 + 1].bounds = ObstacleBounds(1.0 + rng.random(), 5.0 + rng.random())
            tracks[(k + 3) % 11 + 1].timeout_s = 0.1 + 0.3 * rng.random()
        if k == 2050:              # all silent since 2.0 s: only the change itself can restack
            for tr in tracks[1:6]:
                tr.timeout_s = 0.35
        if k % 500 == 0:
            tracks[5].reset()
        every = tset.estimate(t + 1e-3, kernel)
        assert isinstance(every, TrackEstimates) and len(every) == 12
        for tr, e in zip(tracks, every):
            ref = tr.estimate(t + 1e-3)
            _same_estimate(e, ref)
            seen_states.add(ref.state)
        assert np.array_equal(every.tracking, [tr.estimate(t + 1e-3).state is TrackState.TRACKING for tr in tracks])
    assert seen_states == set(TrackState)


def test_estimates_from_objects_come_back_as_they_were():
    tracks = [track(), track(prior=[1.0, 2.0, 3.0]), track()]
    tracks[0].update([0.0, 0.0, 0.0], 0.0)
    tracks[0].update([0.01, 0.0, 0.0], 0.01)
    tracks[1].start(0.0)
    ref = [tr.estimate(0.015) for tr in tracks]
    for a, b in zip(TrackEstimates.of(ref), ref):
        _same_estimate(a, b)
    assert np.array_equal(estimate_tracks(TrackSet(tracks).states(), 0.015), TrackEstimates.of(ref).rows,
                          equal_nan=True)


def test_a_track_keeps_its_own_copy_of_a_sample():
    """A sample handed over in the caller's buffer (a perception node that reuses its array): the
    buffer's next contents do not move the track's last sample."""
    buf = np.zeros(3)
    t = track()
    t.update(buf, 0.0)
    buf[0] = 0.01
    t.update(buf, 0.01)
    buf[:] = 5.0                       # the caller's next frame, not yet handed over
    e = t.estimate(0.01)
    assert e.position.tolist() == [0.01, 0.0, 0.0]
    assert e.velocity.tolist() == pytest.approx([1.0, 0.0, 0.0])
