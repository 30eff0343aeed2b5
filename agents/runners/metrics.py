"""Tracking indices of Table 1, with the definitions the paper leaves open (reading notes 9–11)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MetricDefinitions", "PAPER_DEFINITIONS", "tracking_metrics", "TABLE1"]


@dataclass(frozen=True)
class MetricDefinitions:
    """:param mse_window: the transient window of eq. (54) (the paper's: 0.4–2.4 s).
    :param steady_start: start of the steady stage for ``|e1∞ max|`` (not given; ours: 5 s).
    :param settle_fraction: t_s is the first time |e1| enters the band ``fraction·|e1(0)|``
        (not given; ours: 2 %, i.e. 0.01 rad from x(0) = 0.5)."""

    mse_window: tuple[float, float] = (0.4, 2.4)
    steady_start: float = 5.0
    settle_fraction: float = 0.02

    def describe(self) -> str:
        return (f"t_s = first time |e1| <= {self.settle_fraction:g}*|e1(0)|; "
                f"MSE over {self.mse_window[0]:g}-{self.mse_window[1]:g} s (eq. (54)); "
                f"|e1,inf max| = max |e1| for t >= {self.steady_start:g} s")


PAPER_DEFINITIONS = MetricDefinitions()

#: The paper's Table 1 (Section 5.2): t_s (s), e1 MSE (rad²), steady max |e1| (rad).
TABLE1 = {
    "rbcfc": (0.93, 3.09e-5, 2.84e-4),
    "cbc": (0.68, 1.51e-3, 5.79e-2),
    "afcfc": (0.86, 4.84e-4, 3.39e-2),
}


def tracking_metrics(t: np.ndarray, e1: np.ndarray, defs: MetricDefinitions = PAPER_DEFINITIONS) -> dict[str, float]:
    """``t_s``, ``mse`` and ``steady_max`` of one trajectory, plus ``rms_steady`` (RMS from the
    steady start) and ``rms_after`` (RMS after the MSE window, i.e. once the transient is over).
    NaN where the trajectory is too short."""
    t = np.asarray(t)
    e1 = np.abs(np.asarray(e1))
    lo, hi = defs.mse_window
    w = (t >= lo) & (t <= hi)
    steady = t >= defs.steady_start
    after = t > hi
    band = defs.settle_fraction * e1[0]
    inside = np.flatnonzero(e1 <= band)
    return {
        "t_s": float(t[inside[0]]) if inside.size else float("nan"),
        "mse": float(np.mean(e1[w] ** 2)) if w.any() else float("nan"),
        "steady_max": float(e1[steady].max()) if steady.any() else float("nan"),
        "rms_steady": float(np.sqrt(np.mean(e1[steady] ** 2))) if steady.any() else float("nan"),
        "rms_after": float(np.sqrt(np.mean(e1[after] ** 2))) if after.any() else float("nan"),
    }
