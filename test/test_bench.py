"""bench/bench_perf's inputs time what they say: the random-state replays time the nominal tick
(no contact reaction), since no dynamics join one random state to the next."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_perf  # noqa: E402


def test_random_state_replays_have_no_contact_ticks():
    base = bench_perf.load_scenario("nearby_constrained", 1.0).controller
    calls = bench_perf.random_zone_inputs(base, 60, seed=3)
    seen = bench_perf.replay(base, calls)["ticks_by_status"]
    # with the observer on, the jumps between states read as contacts: why the bench turns it off
    assert seen["contact"] > 30
    timed = bench_perf.replay(bench_perf.random_state_config(base), calls)["ticks_by_status"]
    assert timed["contact"] == 0 and sum(timed.values()) == 60
