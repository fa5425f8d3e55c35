"""The benches' runs over DDS and the machine they ran on, shared by bench_perf ((c), (d), (g))
and bench_composed ((d')): bringup or the sim and a no-work controller as separate processes,
followed through the sim's /diagnostics. Prints nothing but progress."""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from energy_safety_controller.params import BY_NAME  # noqa: E402

DEFAULT_EXECUTOR = BY_NAME["ros.executor"].default
OTHER_EXECUTOR = next(c for c in BY_NAME["ros.executor"].choices if c != DEFAULT_EXECUTOR)


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def machine() -> dict:
    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), platform.processor())
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "load_average_at_start": list(os.getloadavg())}


# -- (c), (d) over DDS --------------------------------------------------------------------------------
def _bringup(args, seconds_wall: float) -> dict:
    """Run bringup (sim, controller, helpers as separate processes); follow the sim's
    /diagnostics from here. Returns the last counts and a steps/s from two diagnostics."""
    return _follow_sim([[sys.executable, "-m", "energy_safety_controller.ros.bringup", *args]], seconds_wall)


def _follow_sim(commands, seconds_wall: float, stop_after=False) -> dict:
    """Start the processes; follow the sim's /diagnostics until the first exits, or for
    seconds_wall (then, with stop_after, SIGINT them all)."""
    import signal  # noqa: PLC0415
    import rclpy  # noqa: PLC0415
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_diagnostics", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    seen = []

    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith(": sim"):
                seen.append((time.monotonic(), {kv.key: kv.value for kv in st.values}))
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for cmd in commands]
    proc = procs[0]
    try:
        t_end = time.monotonic() + seconds_wall
        while all(p.poll() is None for p in procs) and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.2)
        if stop_after:
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
        out = "".join(p.communicate(timeout=300)[0] for p in procs)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    running = [(t, d) for t, d in seen if int(d.get("steps", 0)) > 0]
    rate = None
    if len(running) >= 3:
        (t0, d0), (t1, d1) = running[0], running[-2]   # the last may be at shutdown
        rate = (int(d1["steps"]) - int(d0["steps"])) / (t1 - t0) if t1 > t0 else None
    code = 0 if stop_after and all(p.returncode in (0, -signal.SIGINT) for p in procs) else proc.returncode
    return {"last": running[-1][1] if running else {}, "steps_per_s": rate, "returncode": code,
            "tail": out[-1500:]}


def floor_run(seconds_wall: float, work: Path, realtime: bool, period_s: float = 0.001) -> dict:
    """(g) The sim node against bench/null_controller.py (no work: each state answered at once
    with its own effort): what DDS, rclpy and the sim's step leave for any controller here."""
    files = [ROOT / "config" / "defaults.yaml", ROOT / "config" / "nearby_constrained.yaml"]
    if realtime:
        files.append(params_file(work, "floor_realtime", control_period_s=period_s, **{"sim.mode": "realtime"}))
    sim = [sys.executable, "-m", "energy_safety_controller.ros.sim_node", "--ros-args",
           *(a for f in files for a in ("--params-file", str(f)))]
    r = _follow_sim([sim, [sys.executable, str(ROOT / "bench" / "null_controller.py")]], seconds_wall, stop_after=True)
    out = {"mode": "realtime" if realtime else "lockstep", "seconds_wall": seconds_wall,
           "steps_per_s": r["steps_per_s"], **_sim_counts(r["last"]), "returncode": r["returncode"]}
    if realtime:
        out["period_s"] = period_s
    return out


def _sim_counts(d: dict) -> dict:
    """Steps, held and braked steps, and command latency [µs] from the sim's last diagnostics."""
    steps = int(d.get("steps", 0))
    held, braked = int(d.get("steps_held", 0)), int(d.get("steps_braked", 0))
    return {"steps": steps, "steps_held": held, "steps_braked": braked,
            "held_or_braked_fraction": (held + braked) / steps if steps else None,
            "latency_us": {k: float(d[f"command_latency_{k}_us"]) for k in ("p50", "p99", "max")
                           if f"command_latency_{k}_us" in d}}


def params_file(work: Path, name: str, **values) -> Path:
    """A params file for every node (/**) with these values."""
    f = work / f"{name}.yaml"
    f.write_text("/**:\n  ros__parameters:\n" + "".join(f"    {k}: {v}\n" for k, v in values.items()))
    return f


def lockstep_rate(seconds: float, bag_dir: Path | None, params: Path | None = None) -> dict:
    args = ["--scenario", "nearby_constrained", "--duration", f"{seconds}", "--timeout", "600"]
    if bag_dir is not None:
        args += ["--bag", str(bag_dir)]
    if params is not None:
        args += ["--params", str(params)]
    r = _bringup(args, 900)
    return {"steps_per_s": r["steps_per_s"], "returncode": r["returncode"]}


def realtime_run(seconds: float, work: Path, period_s: float = 0.001, executor: str | None = None,
                 record: bool = True) -> dict:
    from energy_safety_controller.bag_io import NOT_APPLIED, plant_log, read_run  # noqa: PLC0415
    from energy_safety_controller.metrics import energy_excess_per_pair  # noqa: PLC0415
    from energy_safety_controller.safety import EnergyLimitParams  # noqa: PLC0415
    from energy_safety_controller.params import CONTROLLER, SIM, config_from_yaml  # noqa: PLC0415
    executor = executor or DEFAULT_EXECUTOR
    extra = params_file(work, f"realtime_{executor}", control_period_s=period_s, **{"ros.executor": executor})
    bag = work / f"realtime_bag_{executor}"
    r = _bringup(["--scenario", "nearby_constrained", "--realtime", "--duration", f"{seconds}",
                  "--params", str(extra), "--timeout", f"{seconds + 300}"] + (["--bag", str(bag)] if record else []),
                 seconds + 400)
    out = {"executor": executor, "recorder": record, "period_s": period_s, "seconds": seconds,
           **_sim_counts(r["last"]), "returncode": r["returncode"]}
    files = [ROOT / "config" / "defaults.yaml", ROOT / "config" / "nearby_constrained.yaml", extra]
    ctrl, sim = config_from_yaml(files, CONTROLLER), config_from_yaml(files, SIM)
    if record and bag.exists():
        log("(d) judging the real-time run in a PyBullet replica")
        lg = plant_log(read_run(bag), ctrl, sim)
        lim = EnergyLimitParams(ctrl["safety.E_safe_J"], ctrl["safety.k_N"], ctrl["safety.d_safe_m"],
                                ctrl["safety.d_max_m"])
        excess, transient = energy_excess_per_pair(lg["distance"], lg["indicator"], lim)
        worst = np.max(np.where(transient, -np.inf, excess), axis=1)
        known = "outcome" in lg
        solved = np.asarray(lg["outcome"]) == 0 if known else np.zeros(len(worst), bool)
        out["judged_states"] = int(len(worst))
        out["solved_ticks_judged"] = int(solved.sum())
        out["max_energy_excess_solved_J"] = float(max(worst[solved].max(initial=0.0), 0.0)) if known else None
        out["max_energy_excess_J"] = float(max(worst.max(initial=0.0), 0.0))
        not_applied = np.asarray(lg["outcome"]) == NOT_APPLIED if known else np.zeros(len(worst), bool)
        out["not_applied_states_judged"] = int(not_applied.sum())   # the step held an older answer or braked
        out["max_energy_excess_not_applied_J"] = (float(max(worst[not_applied].max(initial=0.0), 0.0))
                                                  if known else None)
    return out


def round_trip(seconds: float, executor: str) -> dict:
    """(g) bench/round_trip.py: two minimal rclpy nodes ping-ponging at 1 kHz."""
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "round_trip.py"), "--seconds", f"{seconds}",
                        "--executor", executor],
                       cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=seconds + 120)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    return {**(json.loads(lines[-1]) if lines else {}), "returncode": r.returncode}
