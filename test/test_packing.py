"""The robot process's records pickled compactly (packing.py) come back exactly as they were."""
import math
import pickle

import numpy as np

from energy_safety_controller.contact import ContactState
from energy_safety_controller.control_loop import Period
from energy_safety_controller.packing import pack_vectors, unpack_vectors


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_vectors_come_back_bit_for_bit_with_nones_nan_and_empty_ones(rng):
    vecs = [rng.normal(size=7), None, np.array([np.nan, np.inf, -0.0, 5e-324]), np.zeros(0), None]
    back = unpack_vectors(*pack_vectors(vecs))
    assert all(_same(a, b) for a, b in zip(vecs, back)) and len(back) == len(vecs)
    back[0][0] = 1.0   # writable, as the arrays they stand for
    assert unpack_vectors(*pack_vectors([None])) == [None]


def test_a_period_and_its_contact_state_survive_the_pipe_exactly(rng):
    c = ContactState(rng.normal(size=7), True, True, 3, "lwr_link_4", 4, "lwr_link_5", rng.normal(size=3),
                     np.full(3, np.nan), "force at link", 1.25, math.nan)
    for p in (Period(0.123, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), "held",
                     tau_applied=rng.normal(size=7), contact_force_N=np.array([0.0, 12.5]),
                     link_contacts={"hand": np.array([0.0, 1.0, -0.0]), "person/forearm": rng.normal(size=3),
                                    "empty": np.zeros(0)},
                     telemetry=None, exec_s=3e-4, lateness_s=2e-5, cycle_s=6e-4),
              Period(0.124, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), "braked",
                     link_contacts={}),
              Period(0.125, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), "braked")):
        back = pickle.loads(pickle.dumps(p, protocol=pickle.HIGHEST_PROTOCOL))
        for f in ("q", "qd", "tau", "tau_applied", "contact_force_N"):
            assert _same(getattr(p, f), getattr(back, f)), f
        if p.link_contacts is None:
            assert back.link_contacts is None
        else:
            assert list(back.link_contacts) == list(p.link_contacts)      # the bodies, in their order
            assert all(_same(p.link_contacts[k], back.link_contacts[k]) for k in p.link_contacts)
        for f in ("t_s", "kind", "telemetry"):
            assert getattr(p, f) == getattr(back, f), f
        for f in ("exec_s", "lateness_s", "cycle_s"):
            assert _same(getattr(p, f), getattr(back, f)), f
    back = pickle.loads(pickle.dumps(c, protocol=pickle.HIGHEST_PROTOCOL))
    for f in ("residual_N_m", "force_N", "point_m", "onset_s", "released_s"):
        assert _same(getattr(c, f), getattr(back, f)), f
    for f in ("active", "reacting", "joint", "link", "loaded_joint", "loaded_link", "method"):
        assert getattr(c, f) == getattr(back, f), f


def test_a_tick_telemetry_comes_back_field_for_field(rng):
    """Telemetry pickles as its values in field order: every field comes back, the pairs (a
    PairTable), the contact state and the conservative points among them."""
    import dataclasses
    from energy_safety_controller.controller import Telemetry
    from energy_safety_controller.failsafe import Outcome
    from energy_safety_controller.pair_telemetry import PAIR_VALUES, PairTable
    c = ContactState(rng.normal(size=7), True, False, 2, "lwr_link_3", 2, "lwr_link_3", rng.normal(size=3),
                     rng.normal(size=3), "pair", 0.5, math.nan)
    pairs = PairTable(rng.normal(size=(3, len(PAIR_VALUES))), np.array([0, 4, 9]), np.array([0, 1, 1]),
                      np.array([False, True, False]), ("a", "b", "c", "d", "e"), ("head", "hand"))
    tel = Telemetry(0.25, pairs, Outcome.RELAXED, "rows relaxed", 7, 2, 3e-5, 0.1, 0.2, 1.5, 0.01, 0.02, 3, True,
                    True, False, True, [0.1, 0.2], rng.normal(size=(4, 3)), ["'hand' broke its bound"], "2 pairs",
                    c, [("a/hand", 140.0)], 2, 1)
    back = pickle.loads(pickle.dumps(tel, protocol=pickle.HIGHEST_PROTOCOL))
    assert isinstance(back, Telemetry)
    for f in dataclasses.fields(Telemetry):
        a, b = getattr(tel, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert _same(a, b), f.name
        elif isinstance(a, ContactState):
            assert _same(a.residual_N_m, b.residual_N_m) and a.link == b.link, f.name
        else:
            assert a == b, f.name
