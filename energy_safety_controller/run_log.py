"""Every period of the robot's loop, kept compact, in the shape `bag_io.read_run` gives a bag, so
that a control_node run is judged in the plant by the same code as a bag (bag_io.plant_log,
bag_io.arm_log). Saved as .npz (our own format: object arrays, loaded with allow_pickle)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .pair_telemetry import pair_column, pair_labels

NOT_APPLIED = 3   # = bag_io.NOT_APPLIED: the step applied a held torque or the brake, not this tick's answer


def pad_rows(rows) -> np.ndarray:
    """Rows of growing length (the person's bodies appear with the first keypoint frame) as one
    array, zero-padded on the right."""
    width = max((len(r) for r in rows), default=0)
    out = np.zeros((len(rows), width))
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


class RunRecorder:
    """Fed from one thread (the executor's), with the loop's Periods taken off its ring buffer."""

    def __init__(self, joint_names, bodies=(), links=()):
        self.names = list(joint_names)
        self.bodies, self.links = list(bodies), list(links)
        self.t, self.q, self.qd, self.tau, self.tau_cmd, self.kind = [], [], [], [], [], []
        self.contact, self.link_contacts = [], []
        self.exec_s, self.lateness_s, self.cycle_s = [], [], []
        self.loop_stats = {}          # LoopStats.summary() at the end
        self.solver, self.energy = [], []
        self.contact_view = []        # per period: the tick's contact view (residual, active, joint, F̂)
        self.obstacles, self.keypoints, self.parameter_events = [], [], []

    def __len__(self):
        return len(self.t)

    def add(self, p) -> None:
        """One Period (records.Period)."""
        self.t.append(p.t_s)
        self.q.append(p.q)
        self.qd.append(p.qd)
        self.tau.append(p.tau_applied if p.tau_applied is not None else np.full(len(p.q), np.nan))
        self.tau_cmd.append(p.tau)
        self.kind.append(p.kind)
        self.exec_s.append(p.exec_s)
        self.lateness_s.append(p.lateness_s)
        self.cycle_s.append(p.cycle_s)
        if p.contact_force_N is not None:
            self.contact.append(p.contact_force_N)
        if p.link_contacts is not None:
            arr = np.zeros((len(self.bodies), len(self.links)))
            for b, row in p.link_contacts.items():
                if b in self.bodies and len(row) == len(self.links):
                    arr[self.bodies.index(b)] = row
            self.link_contacts.append(arr)
        tel = p.telemetry
        c = None if tel is None else tel.contact
        self.contact_view.append(np.concatenate([c.residual_N_m, [float(c.active), float(c.joint)], c.force_N])
                                 if c is not None else np.full(len(p.q) + 5, np.nan))
        applied = p.kind == "commanded" and tel is not None
        self.solver.append({"t_s": p.t_s, "outcome": float(int(tel.outcome)) if applied else float(NOT_APPLIED),
                            "position_error_m": tel.position_error_m if tel is not None else np.nan,
                            # the tick's status where it was not solved (the reason it names)
                            "status": tel.status if tel is not None and not tel.solved else ""})
        if applied and tel.pairs:
            pairs = tel.pairs
            self.energy.append({"t_s": np.array([p.t_s]),
                                "pairs": pair_labels(pairs),
                                "yielding": pair_column(pairs, "yielding").astype(float),
                                "slack_J": pair_column(pairs, "slack").copy(),
                                "distance_m": pair_column(pairs, "distance_m").copy(),   # less the margin
                                "position_margin_m": pair_column(pairs, "position_margin_m").copy(),
                                "energy_limit_J": pair_column(pairs, "energy_limit_J").copy()})

    def add_obstacle(self, topic: str, stamp_s: float, position) -> None:
        self.obstacles.append((topic, stamp_s, np.asarray(position, float)))

    def add_keypoints(self, topic: str, stamp_s: float, keypoints) -> None:
        self.keypoints.append((topic, stamp_s, np.asarray(keypoints, float)))

    def add_parameters(self, t_s: float, changed: dict) -> None:
        self.parameter_events.append((t_s, dict(changed)))

    def run(self) -> dict:
        """The bag_io.read_run dictionary."""
        n, nj = len(self.t), len(self.names)
        stack = (lambda rows: np.array(rows, float).reshape(n, nj))
        return {"t": np.array(self.t, float), "names": self.names, "q": stack(self.q), "qd": stack(self.qd),
                "tau": stack(self.tau), "tau_cmd": stack(self.tau_cmd), "kind": np.array(self.kind),
                "commands_recorded": n, "obstacles": self.obstacles,
                # the person's bodies appear with the first keypoint frame: pad the rows before it
                "contact_force": self._contact_rows(n),
                "energy_telemetry": self.energy, "solver": self.solver,
                "parameter_events": self.parameter_events, "keypoints": self.keypoints,
                "link_contacts": self.link_contacts, "answers": {},
                "exec_s": np.array(self.exec_s, float), "lateness_s": np.array(self.lateness_s, float),
                "cycle_s": np.array(self.cycle_s, float), "loop_stats": self.loop_stats,
                "contact_view": np.array(self.contact_view, float).reshape(n, nj + 5),
                "body_names": np.array(self.bodies)}

    def _contact_rows(self, n: int) -> np.ndarray:
        return pad_rows(self.contact) if len(self.contact) == n and n else np.zeros((n, 1))

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        run = self.run()
        with open(path, "wb") as f:   # a file object: savez adds no second .npz suffix
            np.savez(f, **{k: (v if isinstance(v, np.ndarray) else _objects(v))
                           for k, v in run.items() if k != "answers"})
        return path


def _objects(v) -> np.ndarray:
    """A list (or a scalar) as a 1-D object array, its items untouched."""
    if not isinstance(v, (list, tuple)):
        return np.array(v, dtype=object)
    out = np.empty(len(v), dtype=object)
    for i, x in enumerate(v):
        out[i] = x
    return out


def load_run(path) -> dict:
    """A saved RunRecorder run, as bag_io.read_run returns a bag."""
    with np.load(Path(path), allow_pickle=True) as z:
        run = {k: z[k] for k in z.files}
    for k in ("names", "obstacles", "energy_telemetry", "solver", "parameter_events", "keypoints", "link_contacts"):
        run[k] = list(run[k])
    run["answers"] = {}
    run["loop_stats"] = run["loop_stats"].item() if "loop_stats" in run else {}
    run["commands_recorded"] = int(run["commands_recorded"])
    return run
