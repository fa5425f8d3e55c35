"""Body regions of a person: effective mass m_H and transient-contact energy limit (ISO/TS 15066)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml

from .configs import package_file

PRESETS_FILE = "iso_ts_15066.yaml"


@dataclass(frozen=True)
class BodyRegion:
    name: str
    quasi_static_force_N: float
    spring_constant_N_m: float
    effective_mass_kg: float
    transient_factor: float
    source: str

    @property
    def transient_force_N(self) -> float:
        return self.transient_factor * self.quasi_static_force_N

    @property
    def energy_limit_J(self) -> float:
        return transient_energy_limit(self.transient_force_N, self.spring_constant_N_m)


def transient_energy_limit(force_N: float, spring_constant_N_m: float) -> float:
    """E = F²/(2K): the energy a spring of stiffness K stores at force F [J] (ISO/TS 15066 A.3.2)."""
    return force_N ** 2 / (2.0 * spring_constant_N_m)


def presets_path() -> Path:
    return package_file("config", "body_regions", PRESETS_FILE)


@lru_cache(maxsize=None)
def presets() -> dict[str, BodyRegion]:
    raw = yaml.safe_load(presets_path().read_text())["regions"]
    out = {}
    for name, r in raw.items():
        region = BodyRegion(name, float(r["F_qs_N"]), 1e3 * float(r["K_N_per_mm"]),
                            float(r["m_H_kg"]), float(r["transient_factor"]), str(r["source"]))
        if not (region.quasi_static_force_N > 0 and region.spring_constant_N_m > 0
                and region.effective_mass_kg > 0 and math.isfinite(region.energy_limit_J)):
            raise ValueError(f"{presets_path()}: region '{name}' needs positive F, K and m_H")
        out[name] = region
    return out


REGION_NAMES = ("skull_forehead", "face", "neck", "back_shoulders", "chest", "abdomen", "pelvis",
                "upper_arm_elbow", "lower_arm_wrist", "hand_fingers", "thigh_knee", "lower_leg")


def markdown_table() -> str:
    rows = ["| region | F_qs [N] | factor | F_t [N] | K [N/mm] | m_H [kg] | E = F_t²/2K [J] | source |",
            "|---|---|---|---|---|---|---|---|"]
    for r in presets().values():
        rows.append(f"| {r.name} | {r.quasi_static_force_N:g} | {r.transient_factor:g} | "
                    f"{r.transient_force_N:g} | {r.spring_constant_N_m / 1e3:g} | {r.effective_mass_kg:g} | "
                    f"{r.energy_limit_J:.3f} | {r.source} |")
    return "\n".join(rows)
