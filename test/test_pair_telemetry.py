"""pair_telemetry: the whole arm's pair telemetry as columns reads as the PairTelemetry it stands for."""
import pickle

import numpy as np

from energy_safety_controller.pair_telemetry import (PAIR_VALUES, PairTable, PairTelemetry, pair_column,
                                                     pair_labels)

FRAMES, PARTS = ("link_3", "link_4", "link_5"), ("head", "r_hand")


def _table(rng, n=5):
    t = PairTable(rng.normal(size=(n, len(PAIR_VALUES))), rng.integers(0, 6, n), rng.integers(0, 3, n),
                  rng.random(n) < 0.5, FRAMES, PARTS)
    t.slack[:max(n - 1, 0)] = rng.random(max(n - 1, 0))
    return t


def test_each_row_is_the_pair_it_stands_for():
    rng = np.random.default_rng(3)
    t = _table(rng)
    assert len(t) == 5 and t
    for k, p in enumerate(t):
        assert isinstance(p, PairTelemetry)
        link, part = divmod(int(t.index[k]), len(PARTS))
        assert (p.frame, p.obstacle, p.index, p.zone, p.track) == (FRAMES[link], PARTS[part], t.index[k], t.zone[k],
                                                                   "tracking")
        assert [getattr(p, f) for f in PAIR_VALUES] == t.values[k].tolist()
        assert p.slack == t.slack[k] and p.yielding == bool(t.yielding[k])
        assert t[k] == p and t[k - 5] == p
    assert t[1:3] == [t[1], t[2]] and t == list(t)
    assert pair_labels(t) == [f"{p.frame}/{p.obstacle}" for p in t] == pair_labels(list(t))
    for f in PAIR_VALUES + ("slack", "index", "zone", "yielding"):
        assert np.array_equal(pair_column(t, f), pair_column(list(t), f)), f


def test_a_table_comes_back_from_a_pickle_bit_for_bit():
    rng = np.random.default_rng(4)
    t = _table(rng)
    t.values[0, 0] = np.nan        # a NaN and an infinite value travel as they are
    t.values[1, 4] = np.inf
    back = pickle.loads(pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL))
    assert np.array_equal(back.values, t.values, equal_nan=True) and np.array_equal(back.slack, t.slack)
    assert np.array_equal(back.index, t.index) and np.array_equal(back.zone, t.zone)
    assert np.array_equal(back.yielding, t.yielding) and back.yielding.dtype == bool
    assert (back.frames, back.parts) == (FRAMES, PARTS)
    assert list(map(str, back)) == list(map(str, t))
    empty = pickle.loads(pickle.dumps(_table(rng, 0)))
    assert len(empty) == 0 and empty == [] and not empty
