"""Theory of Sections 4-5 and 7: H_crit, H_min, Fig. 9 regions, contact loss, closed-form amplitude.

All quantities are non-dimensional (Eq. 36, ``tau = Omega t``): ``delta`` damping, ``H``, ``J``
interface forcing of Eq. 43, ``beta`` the half backlash in rad (the paper's ``beta / r_b``).

Corrections to the OCR text, each checked in ``tests/analysis/test_theory.py``:

* Eq. 62: the free-flight particular solution of Eq. 49 is
  ``H / (2 pi sqrt(4 pi^2 + delta^2)) sin(2 pi tau + J + arctan(-2 pi/delta))`` (minus sign,
  as in ``W`` of Eqs. 53-56; the printed ``+ arctan(2 pi/delta)`` does not satisfy Eq. 49).
* Eq. 64: ``C2 = exp(+delta tau_loss) / delta [2 pi + H/sqrt(4 pi^2+delta^2) cos(W_loss)]``
  (the printed ``exp(-delta tau_loss)`` does not satisfy ``x'(tau_loss) = 0``).
* Eq. 65 uses the same ``W_loss`` (``arctan(-2 pi/delta)``).
* Eq. 60 needs the absolute value of the bracket (``|cos W| <= 1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "h_crit",
    "h_crit_exact",
    "eps_crit",
    "h_min",
    "fig9_region",
    "periodic_impact_orbit",
    "contact_loss_tau",
    "FreeFlight",
    "free_flight",
    "closed_form_amplitude",
    "closed_form_amplitudes",
]

TWO_PI = 2.0 * math.pi


def h_crit(delta: float) -> float:
    """Eq. 48: ``H_crit ~ 2 pi delta``, the kappa -> infinity limit of Eq. 47."""
    return TWO_PI * delta


def h_crit_exact(delta: float, kappa: float) -> float:
    """Eq. 47 solved for H: ``H_crit = (2 pi delta / kappa) sqrt((kappa - 4 pi^2)^2 + 4 pi^2 delta^2)``.

    The steady contact solution of Eq. 45 has amplitude Eq. 46; contact is permanent while
    that amplitude stays below the recentring offset ``2 pi delta / kappa``.
    """
    return (TWO_PI * delta / kappa) * math.sqrt((kappa - 4 * math.pi**2) ** 2 + 4 * math.pi**2 * delta**2)


def eps_crit(delta: float) -> float:
    """Drive amplitude at which ``H = H_crit`` without eccentricity: ``delta / sqrt(4 pi^2 + delta^2)``.

    From Eq. 42 (``H = 2 pi eps sqrt(4 pi^2 + delta^2)``) and Eq. 48; 0.3948 rad at delta = 2.7.
    """
    return delta / math.sqrt(TWO_PI**2 + delta**2)


def _bracket(delta: float, m: int, restitution: float) -> float:
    em = math.exp(-delta * m)
    return m * delta / (1.0 + restitution) + m * delta * em / (1.0 - em) - 1.0


def h_min(delta: float, m: int = 1, restitution: float = 1.0) -> float:
    """Eq. 60: least H for which 'one impact per M forcing periods' solutions can exist."""
    if delta <= 0:
        raise ValueError(f"delta must be positive, got {delta}")
    return TWO_PI * math.sqrt(TWO_PI**2 + delta**2) * abs(_bracket(delta, m, restitution))


def fig9_region(h: float, delta: float, m: int = 1, restitution: float = 1.0) -> str:
    """Fig. 9 region of ``(delta, H)``.

    ``A``: permanent contact (H < H_crit) and periodic impacting (H > H_min) coexist;
    ``B``: H above both, the gears always lose contact; ``C``: H below both, never lose
    contact; ``D``: contact is lost (H > H_crit) but no one-impact-per-period orbit (H < H_min).
    """
    above_crit = h > h_crit(delta)
    above_min = h > h_min(delta, m, restitution)
    if above_min and not above_crit:
        return "A"
    if above_min and above_crit:
        return "B"
    if not above_crit:
        return "C"
    return "D"


def periodic_impact_orbit(h: float, j_rad: float, delta: float, m: int = 1, restitution: float = 1.0):
    """Eqs. 57-59: the 'one impact per M periods' orbit on the positive flank, if it exists.

    Returns ``(tau_impact, v_impact, c1_minus_beta, c2)`` for the branch with
    ``arccos`` in ``[0, pi]``, or None when ``|argument| > 1`` (H below H_min, Eq. 60).
    ``c1_minus_beta`` is ``C1 - beta`` so that the orbit is independent of beta.
    """
    root = math.sqrt(TWO_PI**2 + delta**2)
    arg = TWO_PI * root / h * _bracket(delta, m, restitution)
    if abs(arg) > 1.0:
        return None
    w = math.acos(arg)
    phase = j_rad + math.atan(-TWO_PI / delta)
    tau = (w - phase) / TWO_PI
    tau -= math.floor(tau)
    v = TWO_PI * m * delta / (1.0 + restitution)  # Eq. 58
    c2 = TWO_PI * m * math.exp(delta * tau) / (1.0 - math.exp(-delta * m))  # Eq. 57
    amp = h / (TWO_PI * root)
    c1_minus_beta = -amp * math.sin(TWO_PI * tau + phase) - TWO_PI * tau - c2 * math.exp(-delta * tau)  # Eq. 53
    return tau, v, c1_minus_beta, c2


def contact_loss_tau(h: float, j_rad: float, delta: float) -> float | None:
    """Eq. 61: the time in [0, 1) at which ``2 pi delta + H cos(2 pi tau + J)`` turns negative.

    None when ``H <= 2 pi delta`` (no loss of contact).  The root taken is the one where the
    force decreases through zero, ``2 pi tau + J = arccos(-2 pi delta / H)`` in ``(0, pi)``.
    """
    if h <= TWO_PI * delta:
        return None
    return float(_loss_tau(h, j_rad, delta))


def _loss_tau(h, j_rad, delta: float):
    """Eq. 61 elementwise (arrays or scalars with H > 2 pi delta): the root in [0, 1) of the falling force."""
    tau = (np.arccos(-TWO_PI * delta / np.asarray(h, dtype=float)) - j_rad) / TWO_PI
    return tau - np.floor(tau)


@dataclass(frozen=True)
class FreeFlight:
    """Eq. 62 with the constants of Eqs. 64-65 (corrected): ``x(tau)`` in free flight.

    ``h``, ``j_rad``, ``c1``, ``c2`` may also be arrays (one flight per element, broadcast with ``tau``).
    """

    h: float
    j_rad: float
    delta: float
    c1: float
    c2: float

    def _phase(self, tau):
        return TWO_PI * tau + self.j_rad + math.atan(-TWO_PI / self.delta)

    def x(self, tau):
        tau = np.asarray(tau, dtype=float)
        amp = self.h / (TWO_PI * math.sqrt(TWO_PI**2 + self.delta**2))
        return TWO_PI * tau + amp * np.sin(self._phase(tau)) + self.c1 + self.c2 * np.exp(-self.delta * tau)

    def v(self, tau):
        tau = np.asarray(tau, dtype=float)
        amp = self.h / math.sqrt(TWO_PI**2 + self.delta**2)
        return TWO_PI + amp * np.cos(self._phase(tau)) - self.delta * self.c2 * np.exp(-self.delta * tau)

    def a(self, tau):
        tau = np.asarray(tau, dtype=float)
        amp = TWO_PI * self.h / math.sqrt(TWO_PI**2 + self.delta**2)
        return -amp * np.sin(self._phase(tau)) + self.delta**2 * self.c2 * np.exp(-self.delta * tau)


def free_flight(h: float, j_rad: float, delta: float, tau0: float, x0: float, v0: float) -> FreeFlight:
    """Free flight of Eq. 49 from ``x(tau0) = x0``, ``x'(tau0) = v0`` (Eqs. 62-65, and Eq. 67).

    With ``x0 = beta``, ``v0 = 0`` these are Eqs. 63-65; with ``x0 = beta - S``, ``v0 = V`` they are
    the perturbed initial conditions of Eq. 67.
    """
    c1, c2 = _free_flight_constants(h, j_rad, delta, tau0, x0, v0)
    return FreeFlight(h, j_rad, delta, float(c1), float(c2))


def _free_flight_constants(h, j_rad, delta: float, tau0, x0, v0):
    """Eqs. 64-65 (corrected) elementwise: C1, C2 of Eq. 62 from x(tau0) = x0, x'(tau0) = v0."""
    root = math.sqrt(TWO_PI**2 + delta**2)
    w = TWO_PI * tau0 + j_rad + math.atan(-TWO_PI / delta)
    c2 = np.exp(delta * tau0) / delta * (TWO_PI + h / root * np.cos(w) - v0)  # Eq. 64 (corrected)
    c1 = x0 - c2 * np.exp(-delta * tau0) - TWO_PI * tau0 - h / (TWO_PI * root) * np.sin(w)  # Eq. 65
    return c1, c2


def closed_form_amplitude(
    h: float,
    j_rad: float,
    delta: float,
    half_backlash_rad: float,
    loss_perturbation: tuple[float, float] | None = None,
    n_samples: int = 2001,
) -> float:
    """Section 5: the disconnection amplitude ``a = |x_min - beta|`` of Eq. 66 at one point.

    One point of :func:`closed_form_amplitudes` (which holds the equations and their checks).
    """
    out = closed_form_amplitudes(np.array([h], dtype=float), np.array([j_rad], dtype=float), delta,
                                 half_backlash_rad, loss_perturbation, n_samples)
    return float(out[0])


def closed_form_amplitudes(
    h: np.ndarray,
    j_rad: np.ndarray,
    delta: float,
    half_backlash_rad: float,
    loss_perturbation: tuple[float, float] | None = None,
    n_samples: int = 2001,
    chunk_points: int = 256,
) -> np.ndarray:
    """Section 5: the disconnection amplitude ``a = |x_min - beta|`` of Eq. 66, vectorised over points.

    The gears sit on the positive flank until the contact force vanishes (Eq. 61), then fly
    freely (Eq. 62 from the conditions of Eq. 63, or Eq. 67 when ``loss_perturbation = (S, V)``
    with S in rad and V in rad per unit tau, i.e. rad/s divided by Omega) until they return to
    the flank; ``a`` is the largest excursion below the flank, at most the full backlash
    ``2 beta`` (reached when the free flight hits the far flank).  The minimum is found on a
    grid of ``n_samples`` over one period and refined by 60 bisections of ``x' = 0`` between the
    grid neighbours of the grid minimum.

    The flight ends at the first return to the flank at which the contact force
    ``2 pi delta + H cos(2 pi tau + J)`` is positive (a contact that holds).  A return while the
    force is still negative (possible with V > 0 in Eq. 67) would separate again at once, so the
    trajectory is followed through it, as the paper's evaluation of Eq. 62 does.

    Parameters
    ----------
    h, j_rad : array_like
        Interface forcing magnitude H and phase J [rad] (Eqs. 38-41), same shape.
    delta : float
        Non-dimensional damping (Eq. 36).
    half_backlash_rad : float
        beta [rad].
    loss_perturbation : (float, float), optional
        (S [rad], V [rad per unit tau]) of Eq. 67.
    n_samples : int
        Grid points over the period after the loss of contact.
    chunk_points : int
        Points evaluated together (memory: ``chunk_points * n_samples`` doubles a few times).

    Returns
    -------
    numpy.ndarray
        Amplitudes [rad] in the shape of ``h``; 0 where H <= 2 pi delta (no loss of contact).

    Notes
    -----
    Checked (tests/analysis/test_geometry_theory.py): against ``solve_ivp`` integration of Eq. 49
    from the loss of contact, against the event-driven solver's first disconnection (rel 1e-6),
    the limits (0 below 2 pi delta, 2 beta for large H), the Fig. 16 ordering of Eq. 67, and a
    vectorised map equal to its points evaluated one at a time (to 1e-15 rad).
    """
    h = np.asarray(h, dtype=float)
    j_rad = np.asarray(j_rad, dtype=float)
    if h.shape != j_rad.shape:
        raise ValueError(f"h and j_rad differ in shape: {h.shape} vs {j_rad.shape}")
    beta = half_backlash_rad
    s_pert, v_pert = loss_perturbation if loss_perturbation is not None else (0.0, 0.0)
    hf = h.ravel()
    jf = j_rad.ravel()
    out = np.zeros(hf.size)
    root = math.sqrt(TWO_PI**2 + delta**2)
    ph0 = math.atan(-TWO_PI / delta)
    grid = np.linspace(0.0, 1.0, n_samples)
    cos_g, sin_g, exp_g = np.cos(TWO_PI * grid)[None, :], np.sin(TWO_PI * grid)[None, :], np.exp(-delta * grid)[None, :]
    loss = np.flatnonzero(hf > TWO_PI * delta)
    for c0 in range(0, loss.size, max(int(chunk_points), 1)):
        idx = loss[c0 : c0 + chunk_points]
        hh, jj = hf[idx], jf[idx]
        t0 = _loss_tau(hh, jj, delta)  # Eq. 61
        # Eqs. 64-65 from x(t0) = beta - S, x'(t0) = V (Eq. 63 with S = V = 0, Eq. 67)
        c1, c2 = _free_flight_constants(hh, jj, delta, t0, beta - s_pert, v_pert)
        tau = t0[:, None] + grid[None, :]
        # Eq. 62 (FreeFlight.x) on the grid without transcendental calls per sample (angle addition,
        # exp of a sum: sin(w0 + 2 pi g) and e^{-delta (t0 + g)} from per-point and per-sample factors)
        w0 = TWO_PI * t0 + jj + ph0
        sw, cw = np.sin(w0)[:, None], np.cos(w0)[:, None]
        x = (TWO_PI * tau + (hh / (TWO_PI * root))[:, None] * (sw * cos_g + cw * sin_g) + c1[:, None]
             + (c2 * np.exp(-delta * t0))[:, None] * exp_g)
        wf = TWO_PI * t0 + jj  # force phase at t0
        force = TWO_PI * delta + hh[:, None] * (np.cos(wf)[:, None] * cos_g - np.sin(wf)[:, None] * sin_g)
        crossing = (x[:, 1:] >= beta) & (x[:, :-1] < beta) & (force[:, 1:] > 0.0)
        stop = np.where(crossing.any(axis=1), np.argmax(crossing, axis=1) + 1, n_samples)
        seg_len = np.maximum(stop, 2)
        col = np.arange(n_samples)[None, :]
        i = np.argmin(np.where(col < seg_len[:, None], x, np.inf), axis=1)
        rows = np.arange(idx.size)
        x_min = x[rows, i]
        inner = (i > 0) & (i < seg_len - 1)
        if inner.any():
            r = rows[inner]
            lo = tau[r, i[inner] - 1][:, None]
            hi = tau[r, i[inner] + 1][:, None]
            flight = FreeFlight(hh[r][:, None], jj[r][:, None], delta, c1[r][:, None], c2[r][:, None])
            ok = (flight.v(lo) < 0.0) & (flight.v(hi) > 0.0)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                neg = flight.v(mid) < 0.0
                lo = np.where(neg, mid, lo)
                hi = np.where(neg, hi, mid)
            xr = flight.x(0.5 * (lo + hi))
            x_min[r] = np.where(ok[:, 0], np.minimum(x_min[r], xr[:, 0]), x_min[r])
        out[idx] = np.minimum(np.maximum(beta - x_min, 0.0), 2.0 * beta)
    return out.reshape(h.shape)
