"""Paper-style figures: energy vs limit, distance, EE velocity, joints vs limits (Agg backend)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .safety import EnergyLimitParams, energy_limit  # noqa: E402


def plot_run(path, title: str, t, distance, indicator, ee_velocity, qd, tau, qd_limit, tau_limit,
             limit: EnergyLimitParams | None, shown_limit: EnergyLimitParams | None = None,
             contact_force=None, outcome=None, limits_over_time=None) -> None:
    """One PNG with four panels; `limit` is the enforced one, `shown_limit` is drawn if not enforced.

    `outcome` (per tick: 0 solved, 1 relaxed, 2 fallback) shades the non-solved ticks;
    `limits_over_time` (one EnergyLimitParams or None per tick) draws E_limit with the values in
    force at each time (live tuning)."""
    fig, ax = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    lim = limit or shown_limit
    ax[0].plot(t, indicator, label="S (plant) [J]")
    if limits_over_time is not None:
        E = np.array([energy_limit(d, p) if p is not None else np.inf for d, p in zip(distance, limits_over_time)])
        E[~np.isfinite(E)] = np.nan
        ax[0].plot(t, E, "--", label="E_limit(d), values in force [J]")
    elif lim is not None:
        E = np.array([energy_limit(d, lim) for d in distance])
        E[~np.isfinite(E)] = np.nan
        ax[0].plot(t, E, "--", label=("E_limit(d)" if limit else "E_limit(d), not enforced") + " [J]")
    ax[0].set_ylabel("energy [J]")
    top = np.nanmax(np.abs(indicator)) if len(indicator) else 1.0
    if (lim is not None or limits_over_time is not None) and np.any(np.isfinite(E)):
        top = max(top, float(np.nanmax(E)))
    ax[0].set_ylim(min(-0.05 * top, np.nanmin(indicator) * 1.1), 1.2 * top + 1e-3)
    ax[0].legend(loc="upper right")
    ax[0].set_title(title)
    ax[1].plot(t, distance, label="d to obstacle surface [m]")
    if lim is not None:
        ax[1].axhline(lim.d_safe_m, color="g", ls=":", label="d_safe")
        ax[1].axhline(lim.d_max_m, color="r", ls=":", label="d_max")
    if contact_force is not None and np.any(contact_force > 0):
        a2 = ax[1].twinx()
        a2.plot(t, contact_force, color="k", lw=0.8, label="contact force [N]")
        a2.set_ylabel("contact normal force [N]")
    ax[1].set_ylabel("distance [m]")
    if lim is not None:  # keep both zone edges in view
        ax[1].set_ylim(min(0.0, float(np.nanmin(distance))), 1.05 * max(lim.d_max_m, float(np.nanmax(distance))))
    ax[1].legend(loc="upper right")
    for i, c in enumerate("xyz"):
        ax[2].plot(t, ee_velocity[:, i], label=f"Ẋ{c}")
    ax[2].set_ylabel("EE velocity [m/s]")
    ax[2].legend(loc="upper right")
    ax[3].plot(t, np.max(np.abs(qd) / qd_limit, axis=1), label="max_j |q̇_j|/q̇max_j")
    ax[3].plot(t, np.max(np.abs(tau) / tau_limit, axis=1), label="max_j |τ_j|/τmax_j")
    ax[3].axhline(1.0, color="r", ls="--", lw=0.8)
    ax[3].set_ylabel("fraction of limit")
    ax[3].set_xlabel("t [s]")
    ax[3].legend(loc="upper right")
    if outcome is not None and np.any(np.asarray(outcome) > 0):
        shade_outcomes(ax, t, outcome)
        ax[0].legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def shade_outcomes(axes, t, outcome) -> None:
    """Shade the yielding (blue), relaxed (orange) and fallback (red) ticks on every axis; legend
    entries on the first."""
    outcome = np.asarray(outcome)
    for code, color, name in ((4, "tab:blue", "yielding"), (1, "orange", "relaxed"), (2, "red", "fallback"),
                              (5, "tab:purple", "contact reaction")):
        sel = outcome == code
        if sel.any():
            for a in axes:
                a.fill_between(t, 0, 1, where=sel, color=color, alpha=0.15,
                               transform=a.get_xaxis_transform(), step="mid")
            axes[0].plot([], [], color=color, alpha=0.4, lw=6, label=f"{name} ticks ({int(sel.sum())})")
