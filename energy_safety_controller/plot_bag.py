"""plot_bag: the paper's figures from a recorded run (energy vs limit, distance, EE velocity, joints)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .bag_io import limits_in_force, plant_log, read_run
from .dynamics import RobotModel
from .experiments import config_dir, limit_params, worst_pair
from .metrics import NEARBY
from .params import CONTROLLER, SIM, config_from_yaml
from .plotting import plot_run
from .configs import urdf_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="plot_bag", description=__doc__)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--out", required=True, type=Path, help="output directory for PNG figures")
    ap.add_argument("--params", action="append", type=Path, default=[],
                    help="the params files the run used (default: config/defaults.yaml)")
    a = ap.parse_args(argv)
    if not a.bag.is_dir():
        ap.error(f"{a.bag}: no such bag directory")
    for f in a.params:
        if not f.is_file():
            ap.error(f"--params {f}: no such file")
    files = [config_dir() / "defaults.yaml"] + a.params
    ctrl, sim = config_from_yaml(files, CONTROLLER), config_from_yaml(files, SIM)
    run = read_run(a.bag)
    log = plant_log(run, ctrl, sim)
    robot = RobotModel(urdf_path(ctrl))
    a.out.mkdir(parents=True, exist_ok=True)
    name = a.bag.name
    path = a.out / f"{name}.png"
    k = worst_pair(log, limit_params(ctrl) or NEARBY)
    scenario = a.params[-1].stem if a.params else "defaults"
    plot_run(path, f"{scenario}: ROS run {name}, pair {log['pair_names'][k]}", log["t"],
             log["distance"][:, k], log["indicator"][:, k], log["ee_velocity"], log["qd"],
             log["tau_cmd"], robot.velocity_limit, robot.torque_limit, limit_params(ctrl), NEARBY,
             np.max(log["contact_force"], axis=1), log.get("outcome"),
             limits_over_time=limits_in_force(run, ctrl, log["t"]))
    print(f"plot_bag: wrote {path} ({len(log['t'])} states, {log['t'][-1]:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
