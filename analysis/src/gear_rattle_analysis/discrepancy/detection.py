"""Detection of a departure from the rig file: one z per candidate, with a calibrated systematic error.

Every candidate measures one departure of the rig from its rig file (the damping's share, the dry
deceleration's share of the viscous drag, the drive's departure from the command as a share of the
forcing, the backlash's change, the tooth errors' STE RMS).  The measurement has its own standard
error (from its fit or from the runs' scatter), and a systematic error that no standard error
shows: what the method reads on a rig that has no such departure (the drive's recoil from the
impacts, a contact law or friction law other than the model's, the encoders' quantisation
pattern).  The systematic error is a constant per candidate, in the departure's unit, calibrated
on simulated run-sets without any effect (``campaigns/calibration_none.yaml`` and
``campaigns/calibration_long.yaml``, two simulators and several rigs; ``docs/campaigns.md``).

The standard error itself may be too small: it assumes uncorrelated residuals, and quantised
encoders and unmodelled dynamics correlate them.  Each candidate's standard error is therefore taken
``sigma_factor`` times as large, a factor calibrated with the systematic error.  The statistic is

    z = effect / sqrt((k sigma)^2 + systematic^2)                 (``power`` 1)

or, where the effect is estimated as a debiased square (the drive's departure: its mean square
less the noise's, whose noise is ``sigma^2``, a chi-square's),

    z = effect^2 / sqrt((k sigma)^4 + systematic^4)               (``power`` 2)

with ``k`` the ``sigma_factor``.
and a candidate is significant when ``z`` exceeds ``DETECTION_Z``.  A precise measurement is thus
limited by the systematic error alone (``DETECTION_Z * systematic``), a poor one by its own noise
(``DETECTION_Z * k * sigma``): no flat limit.  The pair is calibrated per candidate: for each factor
of a short grid, the smallest systematic error with which at most 5 % of the calibration's ``none``
sets of every rig and simulator exceed ``DETECTION_Z`` (``systematic_reaching``); of these pairs the
one with the smallest median detection limit over the calibration sets.  The report gives each
candidate's ``z``, the threshold and the false-alarm rate measured with it
(``CALIBRATED_FALSE_ALARMS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Detection", "systematic_reaching", "wilson_interval", "Z_95"]

#: the normal quantile of a two-sided 95 % interval
Z_95 = 1.959963984540054


@dataclass(frozen=True)
class Detection:
    """A measured departure ``effect`` with its standard error ``sigma`` and the candidate's calibrated
    ``systematic`` error (all in ``unit``), tested against ``threshold`` (a z); ``sigma_factor``: the
    calibrated factor on ``sigma``.

    ``effect`` may be negative where the test is one-sided (a dry deceleration below zero is no friction).
    NaN ``effect`` or ``sigma``: not measured (``z`` NaN, not significant)."""

    effect: float
    sigma: float
    systematic: float
    unit: str
    threshold: float
    power: int = 1
    sigma_factor: float = 1.0

    @property
    def measured(self) -> bool:
        return math.isfinite(self.effect) and math.isfinite(self.sigma)

    @property
    def z(self) -> float:
        """The statistic (see the module docstring); NaN when not measured, +inf without any error."""
        if not self.measured:
            return float("nan")
        p = self.power
        scale = math.sqrt((self.sigma_factor * self.sigma) ** (2 * p) + self.systematic ** (2 * p))
        value = math.copysign(abs(self.effect) ** p, self.effect)
        if scale <= 0.0:
            return math.copysign(math.inf, value) if value else 0.0
        return value / scale

    @property
    def significant(self) -> bool:
        return bool(self.measured and self.z > self.threshold)

    @property
    def limit(self) -> float:
        """The smallest ``effect`` that is significant with this ``sigma`` (in ``unit``)."""
        p = self.power
        return (self.threshold * math.sqrt((self.sigma_factor * self.sigma) ** (2 * p)
                                           + self.systematic ** (2 * p))) ** (1.0 / p)

    def to_json(self) -> dict:
        """The report's ``detection`` entry of a candidate."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"effect": num(self.effect), "sigma": num(self.sigma), "systematic": num(self.systematic),
                "unit": self.unit, "power": self.power, "sigma_factor": self.sigma_factor, "limit": num(self.limit) if self.measured else None}


def systematic_reaching(effect: float, sigma: float, z: float, power: int = 1) -> float:
    """The smallest systematic error with which a measurement ``effect`` +- ``sigma`` has a statistic
    of at most ``z`` (0 when its own ``sigma`` already does; NaN when not measured).  ``sigma`` here is
    the one the statistic uses (the measured one times the ``sigma_factor``).

    The inverse of :attr:`Detection.z` in its systematic error: ``(|effect|^p / z)^2 = sigma^2p + S^2p``.
    A negative effect of a one-sided test needs none."""
    if not (math.isfinite(effect) and math.isfinite(sigma)):
        return float("nan")
    if effect <= 0.0:
        return 0.0
    p = power
    excess = (effect ** p / z) ** 2 - sigma ** (2 * p)
    return excess ** (1.0 / (2 * p)) if excess > 0.0 else 0.0


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (``(0, 1)`` when ``n == 0``)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low = 0.0 if k == 0 else max(0.0, (centre - half) / (1 + z * z / n))
    high = 1.0 if k == n else min(1.0, (centre + half) / (1 + z * z / n))
    return low, high
