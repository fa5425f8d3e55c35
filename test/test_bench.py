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


def test_the_set_up_times_count_passing_runs_and_say_when_the_latest_failed():
    """The README's set-up line gives the span of the passing runs only, and names a latest run
    that failed instead of hiding it behind the earlier times."""
    import setup_timing  # noqa: PLC0415
    m = {"cpu": "AMD EPYC", "cores": 2, "date": "2026-12-24 03:00 UTC"}
    run = (lambda s, code, commit: {"what": "test", "hog": False, "wall_s": s, "exit_code": code, "commit": commit,
                                    "machine": m})
    assert setup_timing._runs_text([]) == "not measured yet (`make bench-setup`)"
    text = setup_timing._runs_text([run(800.4, 0, "a1"), run(700.0, 0, "b2"), run(100.0, 2, "c3")])
    assert text.startswith("11 min 40 s to 13 min 20 s (2 passing runs, 2026-12-24, AMD EPYC, 2 cores; latest: 11 min 40 s, commit b2)")
    assert "the latest run (commit c3, 2026-12-24 03:00 UTC) **failed** (exit 2)" in text
    assert "failed" not in setup_timing._runs_text([run(100.0, 2, "c3"), run(65.0, 0, "d4")])
