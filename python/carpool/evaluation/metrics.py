"""Per-episode lane-keeping metrics, from the per-step series of one episode.

Each function takes the values after each step of one episode (one entry per step)
and returns one number. :func:`episode_metrics` computes them all; ``carpool.evaluate``
calls it for every episode and averages over episodes.

* ``lateral_rms_m``: RMS of the lateral error e_y, m.
* ``sdlp_m``: SDLP, the standard deviation of lateral position (of e_y about its own
  episode mean), m: the human-factors measure of lane-keeping quality.
* ``heading_rms_rad``: RMS of the heading error e_ψ, rad.
* ``lateral_accel_exceed_fraction``: fraction of the episode's time in which the
  0.5 s moving average of the lateral acceleration exceeds 3 m/s² in magnitude;
* ``lateral_jerk_exceed_fraction``: the same for the lateral jerk (the step-to-step
  rate of change of a_y) and 5 m/s³. These are the comfort limits of ISO 11270
  (lane keeping assistance systems); the fraction is over the steps that have a full
  0.5 s window behind them (none: 0).
* ``comfort_violation_fraction``: the fraction of those steps that break either.
* ``front_saturation_fraction`` / ``rear_saturation_fraction``: fraction of steps in
  which that axle uses at least :data:`SATURATED_UTILIZATION` of its grip
  (|Fy| ≥ 0.95·μ·Fz); ``saturation_fraction``: either axle.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

from carpool.errors import InputError

__all__ = [
    "COMFORT_WINDOW_S",
    "ISO_11270_MAX_LATERAL_ACCEL_MPS2",
    "ISO_11270_MAX_LATERAL_JERK_MPS3",
    "METRIC_NAMES",
    "SATURATED_UTILIZATION",
    "episode_metrics",
    "moving_average",
]

ISO_11270_MAX_LATERAL_ACCEL_MPS2: Final = 3.0
"""ISO 11270's comfort limit on lateral acceleration, m/s²."""

ISO_11270_MAX_LATERAL_JERK_MPS3: Final = 5.0
"""ISO 11270's comfort limit on lateral jerk, m/s³."""

COMFORT_WINDOW_S: Final = 0.5
"""Length of the moving average the comfort limits are checked on, s."""

SATURATED_UTILIZATION: Final = 0.95
"""An axle counts as saturated when |Fy| / (μ·Fz) is at least this."""

METRIC_NAMES: Final = (
    "lateral_rms_m",
    "sdlp_m",
    "heading_rms_rad",
    "lateral_accel_exceed_fraction",
    "lateral_jerk_exceed_fraction",
    "comfort_violation_fraction",
    "front_saturation_fraction",
    "rear_saturation_fraction",
    "saturation_fraction",
)
"""The names :func:`episode_metrics` returns, in order."""

_F = npt.NDArray[np.float64]


def moving_average(values: npt.ArrayLike, window: int) -> _F:
    """Means of every ``window`` consecutive values (``len - window + 1`` of them;
    empty when there are fewer values than ``window``)."""
    v = np.asarray(values, np.float64)
    if window < 1:
        raise InputError(f"window must be >= 1, got {window!r}")
    if len(v) < window:
        return np.empty(0)
    c = np.concatenate(([0.0], np.cumsum(v)))
    return (c[window:] - c[:-window]) / window


def episode_metrics(
    dt_s: float,
    lateral_error_m: npt.ArrayLike,
    heading_error_rad: npt.ArrayLike,
    lateral_accel_mps2: npt.ArrayLike | None = None,
    front_utilization: npt.ArrayLike | None = None,
    rear_utilization: npt.ArrayLike | None = None,
) -> dict[str, float]:
    """The metrics of one episode (see the module docs) from its per-step series.

    Args:
        dt_s: the control period, s.
        lateral_error_m, heading_error_rad: e_y (m) and e_ψ (rad) after each step.
        lateral_accel_mps2: a_y after each step, m/s² (None: comfort metrics NaN).
        front_utilization, rear_utilization: |Fy|/(μ·Fz) of each axle after each step
            (None: saturation metrics NaN).

    Returns:
        A dict keyed by :data:`METRIC_NAMES`. An empty episode gives NaN everywhere.
    """
    e_y = np.asarray(lateral_error_m, np.float64)
    e_psi = np.asarray(heading_error_rad, np.float64)
    nan = float("nan")
    out = dict.fromkeys(METRIC_NAMES, nan)
    if len(e_y) == 0:
        return out
    out["lateral_rms_m"] = float(np.sqrt(np.mean(e_y**2)))
    out["sdlp_m"] = float(np.std(e_y))
    out["heading_rms_rad"] = float(np.sqrt(np.mean(e_psi**2)))
    if lateral_accel_mps2 is not None:
        a_y = np.asarray(lateral_accel_mps2, np.float64)
        window = max(1, round(COMFORT_WINDOW_S / dt_s))
        accel = np.abs(moving_average(a_y, window)) > ISO_11270_MAX_LATERAL_ACCEL_MPS2
        jerk = np.abs(moving_average(np.diff(a_y) / dt_s, window)) > ISO_11270_MAX_LATERAL_JERK_MPS3
        # Align on the steps that have both windows: the jerk series is one shorter.
        accel = accel[1:] if len(accel) > len(jerk) else accel
        out["lateral_accel_exceed_fraction"] = float(np.mean(accel)) if len(accel) else 0.0
        out["lateral_jerk_exceed_fraction"] = float(np.mean(jerk)) if len(jerk) else 0.0
        out["comfort_violation_fraction"] = float(np.mean(accel | jerk)) if len(jerk) else 0.0
    if front_utilization is not None and rear_utilization is not None:
        front = np.asarray(front_utilization, np.float64) >= SATURATED_UTILIZATION
        rear = np.asarray(rear_utilization, np.float64) >= SATURATED_UTILIZATION
        out["front_saturation_fraction"] = float(np.mean(front))
        out["rear_saturation_fraction"] = float(np.mean(rear))
        out["saturation_fraction"] = float(np.mean(front | rear))
    return out
