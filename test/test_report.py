"""make demo's ROS runs: a second run records afresh (the first run's bag is neither in the way
nor silently measured again)."""
import subprocess

import pytest

from energy_safety_controller import human_experiment, report


class Recorded(Exception):
    """Raised by the stand-in for bringup: the test stops once the run would start."""


def _stale_bag(path):
    path.mkdir(parents=True)
    (path / "stale.mcap").write_text("an earlier run")
    return path


def _bringup_sees(bag, seen):
    def fake_run(cmd, *a, **k):
        assert "--bag" in cmd and cmd[cmd.index("--bag") + 1] == str(bag)
        seen.append(bag.exists())
        raise Recorded
    return fake_run


def test_a_second_report_run_replaces_the_earlier_bag(tmp_path, monkeypatch):
    """`make demo` twice: bringup refused the existing bag directory and the demo failed."""
    bag = _stale_bag(tmp_path / "free_motion_bag")
    seen = []
    monkeypatch.setattr(subprocess, "run", _bringup_sees(bag, seen))
    with pytest.raises(Recorded):
        report.ros_run("free_motion", tmp_path)
    assert seen == [False]


def test_a_second_human_experiment_records_the_ros_run_again(tmp_path, monkeypatch):
    """It measured the earlier run's bag again, silently, instead of running today's code."""
    bag = _stale_bag(tmp_path / f"{human_experiment.SCENARIO}_bag")
    seen = []
    monkeypatch.setattr(subprocess, "run", _bringup_sees(bag, seen))
    with pytest.raises(Recorded):
        human_experiment.ros_variant(tmp_path)
    assert seen == [False]


def _bringup_sees_log(path, seen):
    def fake_run(cmd, *a, **k):
        assert "--composed" in cmd and cmd[cmd.index("--plant-log") + 1] == str(path)
        seen.append(path.exists())
        raise Recorded
    return fake_run


@pytest.mark.parametrize("realtime", [False, True])
def test_a_second_composed_run_never_judges_the_earlier_plant_log(tmp_path, monkeypatch, realtime):
    """A composed run whose control_node writes nothing must not be judged on the last run's log."""
    for name, runner in (("free_motion", lambda: report.composed_run("free_motion", tmp_path, realtime)),
                         (human_experiment.SCENARIO, lambda: human_experiment.composed_variant(tmp_path, realtime))):
        path = tmp_path / f"{name}_{'realtime' if realtime else 'fast'}.npz"
        path.write_text("an earlier run")
        seen = []
        monkeypatch.setattr(subprocess, "run", _bringup_sees_log(path, seen))
        with pytest.raises(Recorded):
            runner()
        assert seen == [False]
