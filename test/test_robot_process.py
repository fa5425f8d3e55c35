"""robot_process: the frames between control_node and the robot's process, and the robot side's
inputs (the process itself is run by test_control_node)."""
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from energy_safety_controller.robot_process import FrameReader, FrameWriter, RobotSide
from energy_safety_controller.params import COMPOSED, Config, load_yaml

from ros_helpers import CONFIG, ROOT


def test_frames_cross_a_full_pipe_without_blocking_and_arrive_whole_and_in_order():
    """A writer that outruns its reader never blocks: what the pipe cannot take stays pending,
    goes out as the reader drains, and every frame arrives once, whole, in order."""
    r, w = os.pipe()
    out, inp = FrameWriter(w), FrameReader(r)
    rng = np.random.default_rng(0)
    sent = [("periods", rng.normal(size=int(n))) for n in rng.integers(1, 20_000, 60)]   # ~5 MB > a pipe
    got = []
    for f in sent:
        out.send(f)                        # returns at once, pipe full or not
    assert out.pending, "the test must fill the pipe"
    while len(got) < len(sent):
        got += inp.read()
        out.flush()
    assert [g[0] for g in got] == [s[0] for s in sent]
    assert all(np.array_equal(g[1], s[1]) for g, s in zip(got, sent))
    assert not out.pending and inp.read() == []
    os.close(w)
    inp.read()
    assert inp.eof
    os.close(r)


def test_a_reader_keeps_a_partial_frame_until_its_rest_arrives():
    r, w = os.pipe()
    inp = FrameReader(r)
    other = FrameWriter(os.dup(w))
    other.send(("warn", "x" * 1000), flush=False)
    data = bytes(other.pending)
    os.write(w, data[:7])
    assert inp.read() == []
    os.write(w, data[7:])
    assert inp.read() == [("warn", "x" * 1000)]
    for fd in (r, w, other.fd):
        os.close(fd)


def _composed(scenario, tmp_path):
    from energy_safety_controller.params import composed_yaml  # noqa: PLC0415
    f = tmp_path / "control_node.yaml"
    f.write_text(composed_yaml([CONFIG / "defaults.yaml", CONFIG / f"{scenario}.yaml"]))
    return Config(COMPOSED, load_yaml([f], COMPOSED))


def test_the_robot_side_takes_inputs_as_messages_between_ticks(tmp_path):
    """An obstacle message moves the plant's body and the controller's track, a bad sample warns
    with the fail-safe named, and a config message reaches the controller at its next tick."""
    cfg = _composed("nearby_constrained", tmp_path).replace({"loop.mode": "fast"}, allow_read_only=True)
    periods, warnings = [], []
    side = RobotSide(cfg, periods.append, warnings.append)
    try:
        name = cfg["obstacles.names"][0]
        side.apply(("obstacle", name, np.array([0.5, 0.1, 0.6]), 0.02))
        assert np.allclose(side.plant.obstacle_position(name), [0.5, 0.1, 0.6])
        side.apply(("obstacle", name, np.array([0.5, 0.1, 0.6]), 0.01))   # before the last sample
        assert len(warnings) == 1 and "not after the last one" in warnings[0] \
            and "fail-safe: last valid sample kept" in warnings[0]
        side.apply(("config", cfg.replace({"task.kp_position": 77.0})))
        side.loop.run(0.002)
        assert side.core.config["task.kp_position"] == 77.0 and len(periods) == 2
    finally:
        side.plant.close()


@pytest.mark.parametrize("batched", [False, True])
def test_periods_go_out_whatever_their_kind(batched):
    """A loop that only overruns (every period held or braked) still hands its periods over: they
    carry robot time to /clock, and the person's stamps are taken against it. Pickled one by one
    (real time) or FLUSH_PERIODS at once (fast mode), they arrive whole and in order, the last
    ones with the final send."""
    from energy_safety_controller.control_loop import Period  # noqa: PLC0415
    from energy_safety_controller.robot_process import FLUSH_PERIODS, Outbox, unpickle_periods  # noqa: PLC0415
    r, w = os.pipe()
    inp, box = FrameReader(r), Outbox(FrameWriter(w), batched=batched)
    n = 3 * FLUSH_PERIODS + 3
    for k in range(n):
        box.add(Period(k * 1e-3, np.full(7, float(k)), np.zeros(7), np.zeros(7), "braked"))
    box.send()
    got = [p for f in inp.read() if f[0] == "periods" for p in unpickle_periods(f[1])]
    assert [p.t_s for p in got] == [k * 1e-3 for k in range(n)]
    assert all(p.kind == "braked" and np.all(p.q == k) for k, p in enumerate(got))
    os.close(r)
    os.close(w)


def test_an_input_that_cannot_be_applied_is_dropped_with_a_warning_and_the_loop_goes_on(tmp_path):
    cfg = _composed("nearby_constrained", tmp_path).replace({"loop.mode": "fast"}, allow_read_only=True)
    periods, warnings = [], []
    side = RobotSide(cfg, periods.append, warnings.append)
    try:
        side.apply(("obstacle", "no_such_obstacle", np.zeros(3), 0.0))
        side.apply(("teleport",))
        assert len(warnings) == 2 and all("not applied" in w and "fail-safe" in w for w in warnings), warnings
        side.loop.run(0.002)
        assert [p.kind for p in periods] == ["commanded", "commanded"]
    finally:
        side.plant.close()


FAILING_ROBOT = r"""
import sys
from energy_safety_controller import plant, robot_process
step = plant.LWRPlant.step
def failing(self, tau):
    if self.steps == int(sys.argv[4]):
        raise RuntimeError("injected: the robot interface failed")
    return step(self, tau)
plant.LWRPlant.step = failing
sys.exit(robot_process.serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])))
"""
FAIL_AT_STEP = 25        # the robot interface raises at the step after this many


@pytest.mark.parametrize("mode", ["fast", "realtime"])
def test_a_robot_process_that_fails_hands_over_every_period_it_stepped_then_says_why(tmp_path, mode):
    """The robot interface raises at its 26th step (not a fault of update(), which brakes): the
    process sends the 25 periods it stepped, the last ones not yet a full batch among them, so
    that the plant log holds every step; then "failed" with the reason, and exit code 1."""
    from energy_safety_controller.robot_process import unpickle_periods  # noqa: PLC0415
    cfg = _composed("nearby_constrained", tmp_path).replace({"loop.mode": mode}, allow_read_only=True)
    to_robot, w_in = os.pipe()
    r_out, from_robot = os.pipe()
    proc = subprocess.Popen([sys.executable, "-c", FAILING_ROBOT, str(to_robot), str(from_robot), str(os.getpid()),
                             str(FAIL_AT_STEP)],
                            pass_fds=(to_robot, from_robot), cwd=ROOT, stdin=subprocess.DEVNULL)
    os.close(to_robot)
    os.close(from_robot)
    writer, reader = FrameWriter(w_in), FrameReader(r_out)
    try:
        writer.send(("start", cfg))
        frames, give_up = [], time.monotonic() + 60.0
        while not any(f[0] in ("failed", "done") for f in frames) and not reader.eof:
            assert time.monotonic() < give_up, [f[0] for f in frames]
            frames += reader.read()
            time.sleep(0.01)
        assert proc.wait(timeout=10) == 1
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(w_in)
        os.close(r_out)
    failed = [f[1] for f in frames if f[0] == "failed"]
    assert len(failed) == 1 and "injected: the robot interface failed" in failed[0], failed
    periods = [p for f in frames if f[0] == "periods" for p in unpickle_periods(f[1])]
    assert [round(p.t_s * 1e3) for p in periods] == list(range(FAIL_AT_STEP))
