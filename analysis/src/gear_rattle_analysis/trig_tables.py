"""Explicit tables of harmonics of angles, as numpy forms them: the least-squares design of a profile
fit that its normal equations cannot solve.  Profiles are evaluated and fitted by the harmonic
recurrence (:mod:`gear_rattle_analysis.fourier_sums`); the free flights' twice-integrated harmonics
are formed in :mod:`gear_rattle_analysis.flight_sums`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fourier_design"]


def fourier_design(angle_rad: np.ndarray, harmonics: np.ndarray) -> np.ndarray:
    """The least-squares design ``[1, cos(k theta)..., sin(k theta)...]`` (samples x 1 + 2 K), as
    ``np.hstack([ones, np.cos(arg), np.sin(arg)])`` with ``arg = outer(angle_rad, harmonics)``."""
    arg = np.multiply.outer(np.asarray(angle_rad, dtype=float), np.asarray(harmonics, dtype=float))
    return np.hstack([np.ones((arg.shape[0], 1)), np.cos(arg), np.sin(arg)])
