"""Step-response metrics of simulated trajectories (numpy, for reporting; not traced).

All functions take a time vector ``t`` (N,), a signal ``y`` (N,), its initial value and its
target, and return plain floats. The 2 % band of the thesis is relative to the size of the step
``|target - y0|``; pass ``band_abs`` for signals whose step is zero.
"""

from __future__ import annotations

import numpy as np

from jaxbal import stats

__all__ = ["settling_time", "rise_time", "overshoot", "opposite_motion", "step_metrics"]


def _band(y0, target, band, band_abs):
    if band_abs is not None:
        return float(band_abs)
    step = abs(float(target) - float(y0))
    if step == 0.0:
        raise ValueError("the step is zero: pass band_abs to define the settling band")
    return band * step


def settling_time(t, y, y0, target, band: float = 0.02, band_abs: float | None = None) -> float:
    """First time after which ``|y - target|`` stays within the band; ``inf`` if it never does.

    A trajectory containing NaN never settles.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    tol = _band(y0, target, band, band_abs)
    outside = ~(np.abs(y - target) <= tol)  # NaN counts as outside
    return float(stats.settling_time(t, outside))


def rise_time(t, y, y0, target, fraction: float = 0.9) -> float:
    """First time the signal has covered ``fraction`` of the step; ``inf`` if it never does."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    step = float(target) - float(y0)
    if step == 0.0:
        return float(t[0])
    progress = (y - y0) / step
    hit = np.nonzero(progress >= fraction)[0]
    return float(t[hit[0]]) if hit.size else float("inf")


def overshoot(y, y0, target) -> float:
    """Largest excursion past the target in the direction of the step, in % of the step."""
    y = np.asarray(y, float)
    step = float(target) - float(y0)
    if step == 0.0:
        return 0.0
    return float(max(0.0, np.nanmax(np.sign(step) * (y - target))) / abs(step) * 100.0)


def opposite_motion(y, y0, target) -> float:
    """Largest excursion from ``y0`` *opposite* to the step direction (same unit as ``y``).

    This is the initial wrong-way motion of a non-minimum-phase response: a double pendulum with
    a negative velocity gain first moves away from its command (thesis §3.6.1).
    """
    y = np.asarray(y, float)
    step = float(target) - float(y0)
    if step == 0.0:
        return 0.0
    return float(max(0.0, np.nanmax(-np.sign(step) * (y - y0))))


def step_metrics(t, y, y0, target, band: float = 0.02, band_abs: float | None = None) -> dict:
    """Settling time (s), overshoot (%), opposite motion (rad and % of step), final error."""
    y = np.asarray(y, float)
    step = float(target) - float(y0)
    opp = opposite_motion(y, y0, target)
    return {
        "settling_time_s": settling_time(t, y, y0, target, band, band_abs),
        "rise_time_90pct_s": rise_time(t, y, y0, target),
        "overshoot_pct": overshoot(y, y0, target),
        "opposite_motion_rad": opp,
        "opposite_motion_pct": 100.0 * opp / abs(step) if step else 0.0,
        "final_error_rad": float(y[-1] - target),
    }
