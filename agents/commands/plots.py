"""The figures of the paper's Section 5 (Figures 4–13), drawn from recorded trajectories.

Each figure is one PNG named after the paper's figure (``fig04_…`` … ``fig13_…``) with a title
that names it. Long trajectories are reduced to at most ``max_points`` points per line by a
min/max envelope (each bin keeps its smallest and largest sample, in time order), so a noisy
signal keeps its visible amplitude (Figure 9 is about chattering) while a 10⁵-sample line
costs a few milliseconds to draw. Matplotlib is imported here only, with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from fjm_agents.runners.closed_loop import Trajectory
from fjm_gym._extras import require

__all__ = ["envelope", "moving_average", "write_figures", "FIGURE_FILES"]

#: Paper figure number -> file name written by :func:`write_figures`.
FIGURE_FILES = {
    4: "fig04_tracking_noise.png",
    5: "fig05_error_noise.png",
    6: "fig06_d1_estimate.png",
    7: "fig07_d2_estimate.png",
    8: "fig08_alpha1_z1.png",
    9: "fig09_alpha1dot_z1d.png",
    10: "fig10_tracking_three.png",
    11: "fig11_error_three.png",
    12: "fig12_motor_angle_three.png",
    13: "fig13_torque_three.png",
}

def _label(controller: str) -> str:
    """A controller's name in figures (:attr:`fjm_agents.controllers.registry.ControllerSpec.label`)."""
    from fjm_agents.controllers.registry import spec_of

    return spec_of(controller).label


def _color(controller: str) -> str:
    from fjm_agents.controllers.registry import spec_of

    return spec_of(controller).color


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """Reduce ``(t, y)`` to at most ``max_points`` points keeping each bin's min and max.

    :param t: sample times, increasing.
    :param y: samples, same length as ``t``.
    :param max_points: at most this many points are returned (>= 4).
    """
    t = np.asarray(t)
    y = np.asarray(y)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError(f"t and y must be 1-D of equal length, got {t.shape} and {y.shape}")
    if max_points < 4:
        raise ValueError(f"max_points must be >= 4, got {max_points}")
    n = t.size
    if n <= max_points:
        return t, y
    n_bins = max_points // 2
    size = -(-n // n_bins)  # ceil: the last bin may be short
    pad = n_bins * size - n
    yb = np.concatenate([y, np.full(pad, y[-1])]).reshape(n_bins, size)
    tb = np.concatenate([t, np.full(pad, t[-1])]).reshape(n_bins, size)
    rows = np.arange(n_bins)
    i_min = np.argmin(yb, axis=1)
    i_max = np.argmax(yb, axis=1)
    first = np.minimum(i_min, i_max)  # keep the two extremes in time order
    second = np.maximum(i_min, i_max)
    t_out = np.stack([tb[rows, first], tb[rows, second]], axis=1).ravel()
    y_out = np.stack([yb[rows, first], yb[rows, second]], axis=1).ravel()
    return t_out, y_out


def moving_average(y: np.ndarray, n: int) -> np.ndarray:
    """Centred ``n``-sample moving average (same length; shorter windows at the ends)."""
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(y.size)
    lo = np.maximum(i - n // 2, 0)
    hi = np.minimum(i + n - n // 2, y.size)
    return (c[hi] - c[lo]) / (hi - lo)


def _pyplot():
    require("plots", "matplotlib").use("Agg")
    return require("plots", "matplotlib.pyplot")


def _robust_limits(y: np.ndarray, t: np.ndarray, after: float, margin: float = 0.15) -> tuple[float, float]:
    """y-limits that show the signal after ``after`` seconds (the start-up peaks are clipped)."""
    w = t >= after
    lo, hi = float(np.min(y[w])), float(np.max(y[w]))
    span = max(hi - lo, 1e-12)
    return lo - margin * span, hi + margin * span


def _save(fig, out_dir: Path, number: int, dpi: int, **margins: float) -> Path:
    # Fixed margins: tight_layout would cost one extra draw of every figure.
    fig.subplots_adjust(**{"left": 0.12, "right": 0.98, "bottom": 0.14, "top": 0.9, **margins})
    path = out_dir / FIGURE_FILES[number]
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)
    return path


def write_figures(noise: Trajectory, three: Sequence[Trajectory], out_dir: str | Path,
                  max_points: int = 5000, dpi: int = 100) -> list[Path]:
    """Write Figures 4–13 as PNG into ``out_dir``; return their paths.

    :param noise: the Section 5.1 run (RBCFC on ``paper-noise``): Figures 4–9.
    :param three: the Section 5.2 runs (RBCFC, CBC, AFCFC on ``paper``): Figures 10–13.
    :param out_dir: output folder (created if missing).
    :param max_points: at most this many points per plotted line (:func:`envelope`).
    :param dpi: resolution of the PNGs.
    """
    plt = _pyplot()
    with plt.rc_context({"font.size": 9, "axes.titlesize": 9.5, "legend.fontsize": 8}):
        return _draw(plt, noise, three, Path(out_dir), max_points, dpi)


def _draw(plt, noise: Trajectory, three: Sequence[Trajectory], out_dir: Path, max_points: int, dpi: int) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    size = (7.0, 3.4)

    def line(ax, t, y, **kw):
        te, ye = envelope(t, y, max_points)
        ax.plot(te, ye, linewidth=0.8, **kw)

    n = noise
    ts = n.t[:-1]  # times of the control steps (signals have one sample per step)
    sig = n.signals
    sec51 = "Section 5.1, RBCFC, noise σ = 0.1"

    fig, ax = plt.subplots(figsize=size)
    line(ax, n.t, n.ref[:, 0], color="k", linestyle="--", label="y_d")
    line(ax, n.t, n.x[:, 0], color="tab:red", label="y (true)")
    ax.set(xlabel="t (s)", ylabel="rad", title=f"Figure 4: output y and reference y_d ({sec51})")
    ax.legend(loc="upper right")
    paths.append(_save(fig, out_dir, 4, dpi))

    fig, ax = plt.subplots(figsize=size)
    line(ax, n.t, n.e1, color="tab:red")
    ax.set_ylim(*_robust_limits(n.e1, n.t, 0.5))
    ax.set(xlabel="t (s)", ylabel="e₁ (rad)", title=f"Figure 5: tracking error e₁ ({sec51}; start-up clipped)")
    paths.append(_save(fig, out_dir, 5, dpi))

    for number, k, name in ((6, 0, "d₁"), (7, 1, "d₂")):
        # Top: the raw signals (the measurement noise makes both chatter); bottom: their 10 ms
        # moving averages, where the estimate's tracking of the disturbance is visible.
        fig, (ax, ax_avg) = plt.subplots(2, 1, figsize=(7.0, 5.2), sharex=True)
        true, estimate = n.d[:-1, k], sig[f"d{k + 1}_hat"]
        line(ax, ts, estimate, color="tab:orange", alpha=0.7, label=f"{name} estimate (RESO)")
        line(ax, ts, true, color="k", label=f"{name} (true)")
        ax.set_ylim(*_robust_limits(np.concatenate([true, estimate]), np.concatenate([ts, ts]), 0.2, margin=0.05))
        ax.set(ylabel="rad/s²", title=f"Figure {number}: {name} and its RESO estimate ({sec51}; start-up clipped)")
        ax.legend(loc="upper right")
        true_avg, estimate_avg = moving_average(true, 100), moving_average(estimate, 100)
        line(ax_avg, ts, true_avg, color="k", label="true")
        line(ax_avg, ts, estimate_avg, color="tab:orange", label="estimate")
        ax_avg.set_ylim(*_robust_limits(true_avg, ts, 0.2, margin=0.5))
        ax_avg.set(xlabel="t (s)", ylabel="10 ms moving average")
        ax_avg.legend(loc="upper right")
        paths.append(_save(fig, out_dir, number, dpi, bottom=0.09, top=0.93, hspace=0.08))

    fig, ax = plt.subplots(figsize=size)
    line(ax, ts, sig["alpha1"], color="tab:gray", label="α₁ (SCF input)")
    line(ax, ts, sig["z1"], color="tab:red", label="z₁ (SCF output)")
    ax.set_ylim(*_robust_limits(sig["z1"], ts, 0.5, margin=0.8))
    ax.set(xlabel="t (s)", ylabel="rad/s", title=f"Figure 8: α₁ and z₁ ({sec51})")
    ax.legend(loc="upper right")
    paths.append(_save(fig, out_dir, 8, dpi))

    fig, (ax, ax_z) = plt.subplots(2, 1, figsize=(7.0, 5.2), sharex=True)
    alpha1_dot = np.diff(sig["alpha1"]) / np.diff(ts)  # what a differentiator would give
    line(ax, ts[1:], alpha1_dot, color="tab:gray", label="dα₁/dt (finite difference of α₁)")
    line(ax, ts, sig["z1d"], color="tab:red", label="z₁d (SCF output)")
    ax.set_ylim(*_robust_limits(alpha1_dot, ts[1:], 0.5, margin=0.05))
    ax.set(ylabel="rad/s²", title=f"Figure 9: dα₁/dt and z₁d ({sec51})")
    ax.legend(loc="upper right")
    line(ax_z, ts, sig["z1d"], color="tab:red")
    ax_z.set_ylim(*_robust_limits(sig["z1d"], ts, 0.5))
    ax_z.set(xlabel="t (s)", ylabel="z₁d alone (rad/s²)")
    paths.append(_save(fig, out_dir, 9, dpi, bottom=0.09, top=0.93, hspace=0.08))

    sec52 = "Section 5.2, no noise"
    fig, ax = plt.subplots(figsize=size)
    line(ax, three[0].t, three[0].ref[:, 0], color="k", linestyle="--", label="y_d")
    for tr in three:
        line(ax, tr.t, tr.x[:, 0], color=_color(tr.controller), label=_label(tr.controller))
    ax.set(xlabel="t (s)", ylabel="rad", title=f"Figure 10: output y under the three controllers ({sec52})")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out_dir, 10, dpi))

    fig, (ax, ax_log) = plt.subplots(2, 1, figsize=(7.0, 5.2), sharex=True)
    for tr in three:
        line(ax, tr.t, tr.e1, color=_color(tr.controller), label=_label(tr.controller))
        line(ax_log, tr.t, np.maximum(np.abs(tr.e1), 1e-9), color=_color(tr.controller))
    ax.set_ylim(*_robust_limits(np.concatenate([tr.e1 for tr in three]), np.concatenate([tr.t for tr in three]), 0.5))
    ax.set(ylabel="e₁ (rad)", title=f"Figure 11: tracking error e₁ under the three controllers ({sec52})")
    ax.legend(loc="upper right", fontsize=8)
    ax_log.set_yscale("log")
    ax_log.set_ylim(1e-7, 1.0)
    ax_log.set(xlabel="t (s)", ylabel="|e₁| (rad, log)")
    paths.append(_save(fig, out_dir, 11, dpi, bottom=0.09, top=0.93, hspace=0.08))

    fig, ax = plt.subplots(figsize=size)
    for tr in three:
        line(ax, tr.t, tr.x[:, 2], color=_color(tr.controller), label=_label(tr.controller))
    theta_all = np.concatenate([tr.x[:, 2] for tr in three])
    ax.set_ylim(*_robust_limits(theta_all, np.concatenate([tr.t for tr in three]), 0.3))
    ax.set(xlabel="t (s)", ylabel="θ = x₃ (rad)",
           title=f"Figure 12: motor angle θ under the three controllers ({sec52}; start-up clipped)")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out_dir, 12, dpi))

    fig, (ax_start, ax) = plt.subplots(1, 2, figsize=(9.0, 3.4), gridspec_kw={"width_ratios": [1, 2.2]})
    for tr in three:
        tu = tr.t[:-1]
        first = tu <= 0.2
        ax_start.plot(tu[first], tr.u[first], linewidth=0.8, color=_color(tr.controller))
        line(ax, tu, tr.u, color=_color(tr.controller), label=_label(tr.controller))
    u_all = np.concatenate([tr.u for tr in three])
    ax.set_ylim(*_robust_limits(u_all, np.concatenate([tr.t[:-1] for tr in three]), 0.2))
    ax_start.set(xlabel="t (s)", ylabel="u (N·m)", title="0–0.2 s (full scale)")
    ax.set(xlabel="t (s)", title="0–end (start-up clipped)")
    ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Figure 13: control torque u under the three controllers ({sec52})", fontsize=11)
    paths.append(_save(fig, out_dir, 13, dpi, left=0.09, top=0.83, wspace=0.2))
    return paths
