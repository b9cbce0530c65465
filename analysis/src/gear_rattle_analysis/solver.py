"""Exact event-driven solver of the backlash model (Ottewill, Neild, Wilson 2009, Eqs. 43, 49-50, 61-67).

Non-dimensional model (tau = Omega t, ' = d/dtau, x in rad, x = 0 mid-backlash)::

    free flight   b_neg <= x <= b_pos :  x'' + delta x' = f(tau)                                  (Eq. 49)
    pos. contact  x > b_pos           :  x'' + delta x' + kappa (x - b_pos) + delta_c (x' - b_pos') = f
    neg. contact  x < b_neg           :  the same with b_neg                            (Eq. 43, B of Eq. 29)

with b_pos = +beta + g_pos(tau), b_neg = -beta + g_neg(tau) and f, g_* Fourier series of
fundamental 1 (one forcing period per unit tau).  Two contact laws: ``"stiff"`` (finite kappa,
above) and ``"impact"`` (Eqs. 49-50: restitution on the relative velocity x' - b', plus a stuck
state x = b_pos while the required contact force f - b_pos'' - delta b_pos' stays positive, the
generalisation of Eq. 61; the same on the negative flank with the force negative).

Every region is a linear constant-coefficient ODE with Fourier forcing, so each segment is
evaluated in closed form; region changes are found by bracketing on a step below the fastest
time scale, grazing detection (extremum of the event function inside a step) and Newton
refinement with bisection safeguard.  The kernels are compiled with numba (``solver_core``).
See ``docs/solver.md`` for the derivation, the event logic and the benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np

from . import solver_core as _core

__all__ = [
    "FourierSeries",
    "ModelSpec",
    "SimulationResult",
    "paper_forcing",
    "critical_forcing",
    "free_flight_closed_form",
    "simulate",
    "simulate_batch",
    "simulate_reference",
    "EVENT_NAMES",
]

EVENT_NAMES = {
    _core.EV_ENTER_POS: "enter positive contact",
    _core.EV_LEAVE_POS: "leave positive contact",
    _core.EV_ENTER_NEG: "enter negative contact",
    _core.EV_LEAVE_NEG: "leave negative contact",
    _core.EV_IMPACT_POS: "impact on positive flank",
    _core.EV_STICK_POS: "stick on positive flank",
    _core.EV_LOSS_POS: "loss of contact from positive flank",
    _core.EV_IMPACT_NEG: "impact on negative flank",
    _core.EV_STICK_NEG: "stick on negative flank",
    _core.EV_LOSS_NEG: "loss of contact from negative flank",
}


# ----------------------------------------------------------------------------------------------
# Fourier series
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FourierSeries:
    """Real Fourier series in tau with fundamental 1: mean + sum_k cos_k cos(2 pi k tau) + sin_k sin(2 pi k tau).

    Parameters
    ----------
    mean : float
        Constant term (units of the represented quantity).
    cos, sin : array_like, shape (K,)
        Coefficients of harmonics k = 1..K (missing entries are zero-padded to a common length).

    Notes
    -----
    Represents the forcing f(tau) of Eqs. 43/49 (mean 2 pi delta, Eq. 37) and the boundary
    profiles g_pos, g_neg.  Checked in ``tests/analysis/test_solver.py`` against direct
    evaluation and finite differences.
    """

    mean: float = 0.0
    cos: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sin: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        c = np.atleast_1d(np.asarray(self.cos, dtype=float)).ravel()
        s = np.atleast_1d(np.asarray(self.sin, dtype=float)).ravel()
        n = max(c.size, s.size)
        c = np.pad(c, (0, n - c.size))
        s = np.pad(s, (0, n - s.size))
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s)) and math.isfinite(self.mean)):
            raise ValueError("FourierSeries coefficients must be finite")
        object.__setattr__(self, "mean", float(self.mean))
        object.__setattr__(self, "cos", c)
        object.__setattr__(self, "sin", s)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FourierSeries):
            return NotImplemented
        n = max(self.n_harmonics, other.n_harmonics)
        return (
            self.mean == other.mean
            and np.array_equal(
                np.pad(self.cos, (0, n - self.n_harmonics)), np.pad(other.cos, (0, n - other.n_harmonics))
            )
            and np.array_equal(
                np.pad(self.sin, (0, n - self.n_harmonics)), np.pad(other.sin, (0, n - other.n_harmonics))
            )
        )

    def __hash__(self) -> int:
        k = self.highest_harmonic
        return hash((self.mean, self.cos[:k].tobytes(), self.sin[:k].tobytes()))

    @property
    def n_harmonics(self) -> int:
        """Number of harmonics K carried (including trailing zeros)."""
        return int(self.cos.size)

    @property
    def highest_harmonic(self) -> int:
        """Highest harmonic index with a nonzero coefficient (0 if none)."""
        nz = np.nonzero((self.cos != 0.0) | (self.sin != 0.0))[0]
        return int(nz[-1] + 1) if nz.size else 0

    def complex_coefficients(self) -> np.ndarray:
        """Complex amplitudes Y_k = cos_k - i sin_k, so that the series is mean + sum Re(Y_k e^{i 2 pi k tau})."""
        return self.cos - 1j * self.sin

    def __call__(self, tau: float | np.ndarray) -> float | np.ndarray:
        """Evaluate the series at tau (scalar or array)."""
        tau_arr = np.asarray(tau, dtype=float)
        k = np.arange(1, self.n_harmonics + 1)
        th = 2.0 * np.pi * np.multiply.outer(tau_arr, k)
        out = self.mean + np.cos(th) @ self.cos + np.sin(th) @ self.sin
        return float(out) if np.ndim(out) == 0 else out

    def derivative(self, order: int = 1) -> FourierSeries:
        """The ``order``-th tau derivative as a FourierSeries (zero mean)."""
        if order < 0:
            raise ValueError("order must be >= 0")
        if order == 0:
            return self
        w = 2.0 * np.pi * np.arange(1, self.n_harmonics + 1)
        y = self.complex_coefficients() * (1j * w) ** order
        return FourierSeries(0.0, y.real, -y.imag)

    def __add__(self, other: FourierSeries) -> FourierSeries:
        n = max(self.n_harmonics, other.n_harmonics)
        return FourierSeries(
            self.mean + other.mean,
            np.pad(self.cos, (0, n - self.n_harmonics)) + np.pad(other.cos, (0, n - other.n_harmonics)),
            np.pad(self.sin, (0, n - self.n_harmonics)) + np.pad(other.sin, (0, n - other.n_harmonics)),
        )


def paper_forcing(delta: float, H: float, J_rad: float) -> FourierSeries:
    """Baseline forcing of Eq. 43: f(tau) = 2 pi delta + H cos(2 pi tau + J).

    Parameters
    ----------
    delta : float
        Non-dimensional damping (Eq. 36).
    H : float
        Non-dimensional forcing amplitude at the mesh (Eq. 38), rad per unit tau^2.
    J_rad : float
        Forcing phase (Eq. 39), rad.

    Returns
    -------
    FourierSeries
        mean = 2 pi delta, cos_1 = H cos J, sin_1 = -H sin J (from cos(a + J) = cos a cos J - sin a sin J).

    Notes
    -----
    Checked against direct evaluation of Eq. 43's right-hand side in ``test_paper_forcing_matches_eq43``.
    """
    return FourierSeries(2.0 * np.pi * delta, [H * math.cos(J_rad)], [-H * math.sin(J_rad)])


def critical_forcing(delta: float) -> float:
    """H_crit = 2 pi delta (Eq. 48, the kappa -> infinity limit of Eq. 47).

    Below it the contact force f = 2 pi delta + H cos(2 pi tau + J) of Eq. 49 never changes sign
    (Eq. 61 has no solution); checked by the permanent-contact tests of ``test_solver.py``.
    """
    return 2.0 * np.pi * delta


def free_flight_closed_form(
    tau: np.ndarray | float,
    delta: float,
    H: float,
    J_rad: float,
    tau_loss: float,
    x_loss_rad: float,
    v_loss: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Free-flight solution of Eq. 49 in the paper's form, Eq. 62 with constants of Eqs. 64-65 (signs corrected).

    Implements (with chi = arctan(2 pi / delta), x_l = x(tau_l), v_l = x'(tau_l))::

        x(tau)  = 2 pi tau + H / (2 pi sqrt(4 pi^2 + delta^2)) sin(2 pi tau + J - chi) + C1 + C2 exp(-delta tau)   (62)
        C2 = exp(+delta tau_l) / delta * [2 pi + H / sqrt(4 pi^2 + delta^2) cos(2 pi tau_l + J - chi) - v_l]    (64)
        C1 = x_l - C2 exp(-delta tau_l) - 2 pi tau_l - H / (2 pi sqrt(4 pi^2 + delta^2)) sin(2 pi tau_l + J - chi)  (65)

    The OCR prints ``+ arctan(2 pi/delta)`` in Eqs. 62 and 65 and ``exp(-delta tau_loss)`` in Eq. 64;
    derivation: with u = 2 pi tau + J + phi, x_p = A sin u gives x_p'' + delta x_p' =
    2 pi A (delta cos u - 2 pi sin u) = 2 pi A sqrt(4 pi^2 + delta^2) cos(u + chi), so phi = -chi and
    A = H / (2 pi sqrt(4 pi^2 + delta^2)); the mean 2 pi delta gives the secular term 2 pi tau; Eq. 63
    (x' = v_l) gives C2 with exp(+delta tau_l).  Checked against Eq. 49 by finite differences and
    against the numba free-flight segment in ``tests/analysis/test_solver.py``.

    Parameters
    ----------
    tau : array_like
        Times (non-dimensional).
    delta, H, J_rad : float
        Eq. 43 parameters (J in rad).
    tau_loss : float
        Start of the free flight (loss of contact, Eq. 61).
    x_loss_rad, v_loss : float
        Initial displacement (rad) and velocity (rad per unit tau), Eq. 63 (or Eq. 67).

    Returns
    -------
    x_rad, v : ndarray
        Displacement and velocity.
    """
    tau = np.asarray(tau, dtype=float)
    root = math.sqrt(4.0 * np.pi**2 + delta**2)
    amp = H / (2.0 * np.pi * root)
    chi = math.atan(2.0 * np.pi / delta)
    thl = 2.0 * np.pi * tau_loss + J_rad - chi
    c2 = math.exp(delta * tau_loss) / delta * (2.0 * np.pi + H / root * math.cos(thl) - v_loss)
    c1 = x_loss_rad - c2 * math.exp(-delta * tau_loss) - 2.0 * np.pi * tau_loss - amp * math.sin(thl)
    th = 2.0 * np.pi * tau + J_rad - chi
    e = np.exp(-delta * tau)
    x = 2.0 * np.pi * tau + amp * np.sin(th) + c1 + c2 * e
    v = 2.0 * np.pi + H / root * np.cos(th) - delta * c2 * e
    return x, v


# ----------------------------------------------------------------------------------------------
# Model specification
# ----------------------------------------------------------------------------------------------
ContactLaw = Literal["stiff", "impact"]


@dataclass(frozen=True)
class ModelSpec:
    """One parameter point of the non-dimensional model (Eq. 43 / Eqs. 49-50, 67).

    Parameters
    ----------
    delta : float
        Non-dimensional viscous damping c / (I Omega) (Eq. 36); must be > 0.
    half_backlash_rad : float
        beta, half the backlash as a relative shaft angle, rad.
    forcing : FourierSeries
        f(tau), rad per unit tau^2 (e.g. :func:`paper_forcing`).
    contact_law : {"stiff", "impact"}
        Finite-stiffness contact (Eq. 43 with B of Eq. 29) or restitution law (Eqs. 49-50).
    kappa : float
        Non-dimensional contact stiffness r_b k / (I Omega^2) (Eq. 36), stiff law.
    contact_damping : float
        Non-dimensional contact damping delta_c (stiff law), added to delta inside contact.
    restitution : float
        Coefficient of restitution in [0, 1] (Eq. 50), impact law.
    boundary_pos, boundary_neg : FourierSeries or None
        Zero-mean profiles g_pos, g_neg (rad): b_pos = beta + g_pos, b_neg = -beta + g_neg.
    loss_perturbation : (S_rad, V) or None
        Eq. 67 (impact law only): on each loss of contact from the positive flank start free
        flight at x = b_pos - S, x' = b_pos' + V.  V is the relative velocity x' - b_pos'
        (rad per unit tau): V < 0 moves away from the flank into the gap, V > 0 towards it.
    stick_velocity : float
        Impact law: an impact whose rebound relative speed is below this value ends the Zeno
        chatter sequence and the gear sticks (if the contact force holds), rad per unit tau.

    Notes
    -----
    Implements the parameters of Eqs. 36, 43, 49-50 and 67.  Validation (delta > 0, zero-mean
    boundaries, restitution in [0, 1]) is checked in ``test_invalid_spec_rejected``.
    """

    delta: float
    half_backlash_rad: float
    forcing: FourierSeries
    contact_law: ContactLaw = "stiff"
    kappa: float = 1e5
    contact_damping: float = 0.0
    restitution: float = 0.7
    boundary_pos: FourierSeries | None = None
    boundary_neg: FourierSeries | None = None
    loss_perturbation: tuple[float, float] | None = None
    stick_velocity: float = 1e-6

    def __post_init__(self) -> None:
        if not (self.delta > 0.0 and math.isfinite(self.delta)):
            raise ValueError(f"delta must be > 0, got {self.delta!r}")
        if not (self.half_backlash_rad > 0.0):
            raise ValueError(f"half_backlash_rad must be > 0, got {self.half_backlash_rad!r}")
        if self.contact_law not in ("stiff", "impact"):
            raise ValueError(f"contact_law must be 'stiff' or 'impact', got {self.contact_law!r}")
        if not (self.kappa > 0.0):
            raise ValueError("kappa must be > 0")
        if self.contact_damping < 0.0:
            raise ValueError("contact_damping must be >= 0")
        if not (0.0 <= self.restitution <= 1.0):
            raise ValueError("restitution must be in [0, 1]")
        for name in ("boundary_pos", "boundary_neg"):
            b = getattr(self, name)
            if b is not None and b.mean != 0.0:
                raise ValueError(f"{name} must have zero mean (the mean is the half backlash)")
        if self.loss_perturbation is not None and len(self.loss_perturbation) != 2:
            raise ValueError("loss_perturbation must be (S_rad, V)")


@dataclass(frozen=True)
class SimulationResult:
    """Output of :func:`simulate` (and :func:`simulate_reference`).

    Attributes
    ----------
    amplitudes_rad : ndarray, shape (n_periods,)
        Disconnection amplitude a_k = max(0, beta - min_{tau in period k} x(tau)), rad (NaN from the
        period in which the run stopped if the event budget was exhausted, ``status == 1``).
    far_flank_hit : ndarray of bool, shape (n_periods,)
        The negative flank b_neg was reached during period k.
    min_x_rad : ndarray, shape (n_periods,)
        min of x over each period, rad.  Exact (interior extrema refined) whenever it is below
        beta; above beta it may be taken from the step points only (it then does not enter a_k).
    samples_tau, samples_x, samples_v : ndarray
        Dense output at the requested times (NaN outside the simulated span).
    n_events : int
        Number of region changes / impacts.
    event_tau, event_kind : ndarray
        Event log (kinds: :data:`EVENT_NAMES`), truncated at its capacity.
    contact_loss_tau : ndarray
        Times of loss of contact from the positive flank.
    status : int
        0 ok, 1 the event budget was exhausted (the run stopped early).
    n_steps : int
        Number of bracketing steps taken.
    n_evaluations : int
        Number of closed-form state evaluations (work measure; the state at a segment start
        comes from the fit and is not counted).
    """

    amplitudes_rad: np.ndarray
    far_flank_hit: np.ndarray
    min_x_rad: np.ndarray
    samples_tau: np.ndarray
    samples_x: np.ndarray
    samples_v: np.ndarray
    n_events: int
    event_tau: np.ndarray
    event_kind: np.ndarray
    contact_loss_tau: np.ndarray
    status: int = 0
    n_steps: int = 0
    n_evaluations: int = 0


# ----------------------------------------------------------------------------------------------
# packing of the closed forms
# ----------------------------------------------------------------------------------------------
def _padded(fs: FourierSeries | None, K: int) -> np.ndarray:
    if fs is None:
        return np.zeros(K, dtype=complex)
    y = fs.complex_coefficients()
    return np.pad(y, (0, K - y.size))


def _n_harm(spec: ModelSpec) -> int:
    return max(
        1,
        spec.forcing.n_harmonics,
        spec.boundary_pos.n_harmonics if spec.boundary_pos is not None else 0,
        spec.boundary_neg.n_harmonics if spec.boundary_neg is not None else 0,
    )


def _pack(spec: ModelSpec, K: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form coefficients of every region (layout in ``solver_core``'s docstring).

    Free flight (Eq. 49): x_p = mean/delta * tau + sum Re(X_k e^{i w_k tau}), X_k = F_k / (-w_k^2 + i w_k delta).
    Contact (Eq. 43): x_p = +-beta + mean/kappa + sum Re(X_k e^{i w_k tau}),
    X_k = (F_k + (kappa + i w_k delta_c) G_k) / (kappa - w_k^2 + i w_k (delta + delta_c)).
    Stuck (impact law): x = b, contact force R = mean + sum Re((F_k + (w_k^2 - i w_k delta) G_k) e^{i w_k tau}).
    """
    if K is None:
        K = _n_harm(spec)
    delta = spec.delta
    beta = spec.half_backlash_rad
    kappa = spec.kappa
    dc = spec.contact_damping if spec.contact_law == "stiff" else 0.0
    D = delta + dc
    F = _padded(spec.forcing, K)
    Gp = _padded(spec.boundary_pos, K)
    Gn = _padded(spec.boundary_neg, K)
    w = 2.0 * np.pi * np.arange(1, K + 1)
    coef = np.zeros((9, K), dtype=complex)
    coef[0] = F / (-(w**2) + 1j * w * delta)
    den = kappa - w**2 + 1j * w * D
    coef[1] = (F + (kappa + 1j * w * dc) * Gp) / den
    coef[2] = (F + (kappa + 1j * w * dc) * Gn) / den
    coef[3] = Gp
    coef[4] = Gn
    coef[5] = Gp
    coef[6] = Gn
    coef[7] = F + (w**2 - 1j * w * delta) * Gp
    coef[8] = F + (w**2 - 1j * w * delta) * Gn
    m = spec.forcing.mean
    mp = np.zeros(_core.MP_N)
    mp[_core.MP_DELTA] = delta
    mp[_core.MP_BETA] = beta
    mp[_core.MP_KAPPA] = kappa
    mp[_core.MP_DAMP] = D
    a = 0.5 * D
    disc = kappa - a * a
    if abs(disc) <= 1e-12 * kappa:
        mp[_core.MP_HOMTYPE] = 2.0
        mp[_core.MP_R1] = -a
    elif disc > 0.0:
        mp[_core.MP_HOMTYPE] = 0.0
        mp[_core.MP_OM] = math.sqrt(disc)
    else:
        mp[_core.MP_HOMTYPE] = 1.0
        sq = math.sqrt(-disc)
        mp[_core.MP_R1] = -a + sq
        mp[_core.MP_R2] = -a - sq
    mp[_core.MP_A] = a
    mp[_core.MP_MEAN] = m
    mp[_core.MP_P1] = m / delta
    mp[_core.MP_CPOS] = beta + m / kappa
    mp[_core.MP_QS] = m / kappa
    mp[_core.MP_CNEG] = -beta + m / kappa
    mp[_core.MP_E] = spec.restitution
    mp[_core.MP_VSTICK] = spec.stick_velocity
    mp[_core.MP_MODE] = 1.0 if spec.contact_law == "impact" else 0.0
    if spec.loss_perturbation is not None and spec.contact_law == "impact":
        mp[_core.MP_PERT] = 1.0
        mp[_core.MP_S] = float(spec.loss_perturbation[0])
        mp[_core.MP_V] = float(spec.loss_perturbation[1])
    mp[_core.MP_TOLH] = 1e-12 * beta
    mp[_core.MP_TOLV] = 1e-12 * max(1.0, abs(m) / delta)
    mp[_core.MP_TOLR] = 1e-12 * (abs(m) + float(np.sum(np.abs(coef[7]))) + float(np.sum(np.abs(coef[8]))))
    k_eff = max(
        1,
        spec.forcing.highest_harmonic,
        spec.boundary_pos.highest_harmonic if spec.boundary_pos is not None else 0,
        spec.boundary_neg.highest_harmonic if spec.boundary_neg is not None else 0,
    )
    dt_free = min(1.0 / (16.0 * k_eff), 0.25 / delta)
    mp[_core.MP_DTFREE] = dt_free
    mp[_core.MP_DTCON] = (
        min(dt_free, 2.0 * np.pi / (8.0 * math.sqrt(kappa))) if spec.contact_law == "stiff" else dt_free
    )
    mp[_core.MP_SUMW1] = float(np.sum(w * np.abs(coef[1])))
    mp[_core.MP_M6P] = float(np.sum(w**6 * (np.abs(coef[0]) + np.abs(Gp))))
    mp[_core.MP_M6N] = float(np.sum(w**6 * (np.abs(coef[0]) + np.abs(Gn))))
    mp[_core.MP_M4F] = float(np.sum(w**4 * np.abs(coef[0])))
    mp[_core.MP_M4P] = float(np.sum(w**4 * np.abs(coef[1])))
    mp[_core.MP_M4N] = float(np.sum(w**4 * np.abs(coef[2])))
    mp[_core.MP_SQK] = math.sqrt(kappa)
    mp[_core.MP_HASGP] = 1.0 if np.any(Gp != 0) else 0.0
    mp[_core.MP_HASGN] = 1.0 if np.any(Gn != 0) else 0.0
    return mp, coef


#: points per work item of the dynamic schedule of :func:`simulate_batch` (small against a
#: 64 x 64 map, large against the ~1 us cost of taking one)
_BATCH_CHUNK = 4


# ----------------------------------------------------------------------------------------------
# public simulation API
# ----------------------------------------------------------------------------------------------
def simulate(
    spec: ModelSpec,
    n_periods: int,
    x0: float | None = None,
    v0: float | None = None,
    tau0: float = 0.0,
    sample_tau: np.ndarray | Sequence[float] | None = None,
    max_events: int | None = None,
    event_capacity: int = 100_000,
) -> SimulationResult:
    """Simulate one parameter point exactly (closed-form segments, event-driven).

    Parameters
    ----------
    spec : ModelSpec
        The model.
    n_periods : int
        Number of forcing periods; period k covers tau in [tau0 + k, tau0 + k + 1).
    x0, v0 : float, optional
        Initial displacement (rad) and velocity (rad per unit tau).  Default: resting on the
        positive flank, x = b_pos(tau0) + mean/kappa, x' = b_pos'(tau0) (stiff law) or stuck on
        it (impact law; free at the flank if the contact force there is not positive).
    tau0 : float
        Initial time.
    sample_tau : array_like, optional
        Sorted times at which x and x' are returned (dense output).
    max_events : int, optional
        Event budget (default 10000 per period); the run stops with status 1 if exhausted.
    event_capacity : int
        Length of the returned event log.

    Returns
    -------
    SimulationResult

    Notes
    -----
    Implements Eq. 43 (stiff) or Eqs. 49-50 plus the stuck state of Eq. 61 (impact), with the
    Eq. 67 loss perturbation.  Checked against scipy ``solve_ivp`` with region events and restarts
    (``tests/analysis/test_solver.py``).
    """
    n_periods = int(n_periods)
    if n_periods < 1:
        raise ValueError("n_periods must be >= 1")
    if (x0 is None) != (v0 is None):
        raise ValueError("give both x0 and v0 or neither")
    mp, coef = _pack(spec)
    st = np.ascontiguousarray(np.asarray([] if sample_tau is None else sample_tau, dtype=float).ravel())
    if st.size and np.any(np.diff(st) < 0):
        raise ValueError("sample_tau must be sorted")
    if max_events is None:
        max_events = 10_000 * n_periods + 1000
    amp = np.zeros(n_periods)
    far = np.zeros(n_periods, dtype=np.bool_)
    minx = np.zeros(n_periods)
    sx = np.full(st.size, np.nan)
    sv = np.full(st.size, np.nan)
    cap = int(event_capacity)
    evt = np.zeros(cap)
    evk = np.zeros(cap, dtype=np.int64)
    lt = np.zeros(cap)
    cnt = np.zeros(5, dtype=np.int64)
    _core.simulate_kernel(
        mp,
        coef,
        n_periods,
        float(tau0),
        0 if x0 is None else 1,
        float(x0 or 0.0),
        float(v0 or 0.0),
        st,
        int(max_events),
        amp,
        far,
        minx,
        sx,
        sv,
        evt,
        evk,
        lt,
        cnt,
    )
    n_ev = int(cnt[0])
    n_loss = int(cnt[1])
    return SimulationResult(
        amplitudes_rad=amp,
        far_flank_hit=far,
        min_x_rad=minx,
        samples_tau=st,
        samples_x=sx,
        samples_v=sv,
        n_events=n_ev,
        event_tau=evt[: min(n_ev, cap)].copy(),
        event_kind=evk[: min(n_ev, cap)].copy(),
        contact_loss_tau=lt[: min(n_loss, cap)].copy(),
        status=int(cnt[2]),
        n_steps=int(cnt[3]),
        n_evaluations=int(cnt[4]),
    )


def simulate_batch(
    specs: Sequence[ModelSpec] | ModelSpec,
    n_periods: int,
    H: np.ndarray | None = None,
    J_rad: np.ndarray | None = None,
    tau0: float = 0.0,
    max_events: int | None = None,
    return_far_flank: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Simulate many parameter points in parallel (numba ``prange``, default initial state).

    Parameters
    ----------
    specs : ModelSpec or sequence of ModelSpec
        Either a list of specs, or one base spec combined with arrays ``H``, ``J_rad``: then
        point i uses the base spec with its forcing's first harmonic replaced by
        H[i] cos(2 pi tau + J[i]) (Eq. 43; the mean and higher harmonics are kept).
    n_periods : int
        Forcing periods per point.
    H, J_rad : array_like, optional
        Forcing amplitudes and phases (same shape), with a single base spec.
    tau0 : float
        Initial time.
    max_events : int, optional
        Event budget per point (default 10000 per period).
    return_far_flank : bool
        Also return the per-period far-flank flags.

    Returns
    -------
    amplitudes_rad : ndarray, shape (n_points, n_periods)
        (and far_flank_hit, same shape, if requested).  A point whose event budget was exhausted
        has NaN amplitudes from the period it stopped in.

    Notes
    -----
    Same kernel as :func:`simulate`; checked against it in ``tests/analysis/test_solver.py``.
    """
    n_periods = int(n_periods)
    if isinstance(specs, ModelSpec):
        if H is None or J_rad is None:
            raise ValueError("a single base spec needs H and J_rad arrays")
        H = np.asarray(H, dtype=float).ravel()
        J_rad = np.asarray(J_rad, dtype=float).ravel()
        if H.shape != J_rad.shape:
            raise ValueError("H and J_rad must have the same shape")
        base = specs
        K = _n_harm(base)
        mp0, coef0 = _pack(base, K)
        n = H.size
        mp_all = np.repeat(mp0[None, :], n, axis=0)
        coef_all = np.repeat(coef0[None, :, :], n, axis=0)
        c_old = base.forcing.cos[0] if base.forcing.n_harmonics else 0.0
        s_old = base.forcing.sin[0] if base.forcing.n_harmonics else 0.0
        # the forcing enters the coefficient rows linearly: replace the first-harmonic part
        dF = (H * np.cos(J_rad) - c_old) - 1j * (-H * np.sin(J_rad) - s_old)
        w = 2.0 * np.pi
        D = base.delta + (base.contact_damping if base.contact_law == "stiff" else 0.0)
        den = base.kappa - w**2 + 1j * w * D
        coef_all[:, 0, 0] += dF / (-(w**2) + 1j * w * base.delta)
        coef_all[:, 1, 0] += dF / den
        coef_all[:, 2, 0] += dF / den
        coef_all[:, 7, 0] += dF
        coef_all[:, 8, 0] += dF
        wk = w * np.arange(1, K + 1)
        mp_all[:, _core.MP_SUMW1] = np.sum(wk * np.abs(coef_all[:, 1, :]), axis=1)
        mp_all[:, _core.MP_M6P] = np.sum(wk**6 * (np.abs(coef_all[:, 0, :]) + np.abs(coef_all[:, 5, :])), axis=1)
        mp_all[:, _core.MP_M6N] = np.sum(wk**6 * (np.abs(coef_all[:, 0, :]) + np.abs(coef_all[:, 6, :])), axis=1)
        for col, row in ((_core.MP_M4F, 0), (_core.MP_M4P, 1), (_core.MP_M4N, 2)):
            mp_all[:, col] = np.sum(wk**4 * np.abs(coef_all[:, row, :]), axis=1)
        tolr = np.abs(mp0[_core.MP_MEAN]) + np.sum(np.abs(coef_all[:, 7, :]), axis=1)
        tolr += np.sum(np.abs(coef_all[:, 8, :]), axis=1)
        mp_all[:, _core.MP_TOLR] = 1e-12 * tolr
    else:
        specs = list(specs)
        n = len(specs)
        K = max(_n_harm(s) for s in specs) if n else 1
        mp_all = np.zeros((n, _core.MP_N))
        coef_all = np.zeros((n, 9, K), dtype=complex)
        for i, s in enumerate(specs):
            mp_all[i], coef_all[i] = _pack(s, K)
    if max_events is None:
        max_events = 10_000 * n_periods + 1000
    amp = np.zeros((n, n_periods))
    far = np.zeros((n, n_periods), dtype=np.bool_)
    status = np.zeros(n, dtype=np.int64)
    if n:
        _core.batch_kernel(
            np.ascontiguousarray(mp_all),
            np.ascontiguousarray(coef_all),
            n_periods,
            float(tau0),
            int(max_events),
            amp,
            far,
            status,
            _BATCH_CHUNK,
            int(numba.get_num_threads()),
        )
    return (amp, far) if return_far_flank else amp


# ----------------------------------------------------------------------------------------------
# reference integrator (scipy solve_ivp with region events and restarts)
# ----------------------------------------------------------------------------------------------
def _fs_fast(fs: FourierSeries | None) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    if fs is None or fs.n_harmonics == 0:
        return 0.0, np.zeros(0), np.zeros(0), np.zeros(0)
    k = np.arange(1, fs.n_harmonics + 1, dtype=float)
    return fs.mean, 2.0 * np.pi * k, fs.cos.copy(), fs.sin.copy()


def simulate_reference(
    spec: ModelSpec,
    n_periods: int,
    *,
    method: str = "DOP853",
    rtol: float = 1e-11,
    atol: float = 1e-13,
    tau0: float = 0.0,
    x0: float | None = None,
    v0: float | None = None,
    sample_tau: np.ndarray | Sequence[float] | None = None,
    grid_per_period: int = 2000,
    max_step: float = np.inf,
) -> SimulationResult:
    """Reference solution by scipy ``solve_ivp`` with terminal events on region boundaries and restarts.

    Independent of the closed forms: the right-hand sides of Eq. 43 / Eq. 49 are integrated
    numerically; the impact law (Eq. 50) is applied at the events; the stuck state of the impact
    law follows x = b_pos exactly until the contact force f - b'' - delta b' changes sign
    (found with ``brentq`` on a grid).  Per-period minima of x use the dense output on a grid of
    ``grid_per_period`` points refined at sign changes of x'.

    Parameters
    ----------
    spec : ModelSpec
        The model (same conventions as :func:`simulate`).
    n_periods : int
        Number of forcing periods.
    method, rtol, atol : str, float, float
        ``solve_ivp`` settings.
    tau0, x0, v0, sample_tau
        As in :func:`simulate`.
    grid_per_period : int
        Evaluation grid of the dense output for the per-period minima.
    max_step : float
        ``solve_ivp`` max_step.  solve_ivp only sees sign changes of an event function between
        accepted steps, so a boundary excursion shorter than a step (a graze) is missed unless
        max_step is below its duration.

    Returns
    -------
    SimulationResult
        ``n_steps`` holds the number of right-hand-side evaluations.

    Notes
    -----
    Implements Eq. 43 / Eqs. 49-50 / Eq. 67 by numerical integration.  Cross-checked against
    :func:`simulate` (agreement 1e-10 to 1e-15 rad over two periods, ``test_solver.py``).
    """
    problem = _ReferenceProblem(spec)
    reg, y = problem.initial_state(float(tau0), x0, v0)
    path = _integrate_reference(problem, reg, y, float(tau0), tau0 + n_periods, n_periods,
                                dict(method=method, rtol=rtol, atol=atol, max_step=max_step))
    st = np.asarray([] if sample_tau is None else sample_tau, dtype=float).ravel()
    minx, far, sx, sv = _period_minima(path, tau0, n_periods, st, grid_per_period)
    amp = np.maximum(0.0, spec.half_backlash_rad - minx)
    return SimulationResult(
        amplitudes_rad=amp,
        far_flank_hit=far,
        min_x_rad=minx,
        samples_tau=st,
        samples_x=sx,
        samples_v=sv,
        n_events=len(path.event_tau),
        event_tau=np.asarray(path.event_tau),
        event_kind=np.asarray(path.event_kind, dtype=np.int64),
        contact_loss_tau=np.asarray(path.contact_loss_tau),
        status=0,
        n_steps=path.n_rhs_evaluations,
    )


def _fourier_at(t: float, w: np.ndarray, c: np.ndarray, s: np.ndarray, order: int = 0) -> float:
    """A Fourier series without its mean (angular frequencies ``w``) or its derivative of ``order`` at ``t``."""
    if w.size == 0:
        return 0.0
    th = w * t
    if order == 0:
        return float(np.dot(c, np.cos(th)) + np.dot(s, np.sin(th)))
    if order == 1:
        return float(np.dot(w * s, np.cos(th)) - np.dot(w * c, np.sin(th)))
    return float(-np.dot(w * w * c, np.cos(th)) - np.dot(w * w * s, np.sin(th)))


class _ReferenceProblem:
    """Eq. 43 / Eqs. 49-50 of one :class:`ModelSpec` as scalar functions for ``solve_ivp``.

    Regions: ``"free"`` (Eq. 49), ``"pos"`` / ``"neg"`` (the compliant contact of the stiff law
    at the positive / negative flank), ``"spos"`` / ``"sneg"`` (the impact law's stuck state on a
    flank, x = b exactly).
    """

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        self.delta = spec.delta
        self.beta = spec.half_backlash_rad
        self.kappa = spec.kappa
        self.contact_damping = spec.contact_damping
        self.impact = spec.contact_law == "impact"
        self.fm, self._fw, self._fc, self._fs = _fs_fast(spec.forcing)
        _, self._pw, self._pc, self._ps = _fs_fast(spec.boundary_pos)
        _, self._nw, self._nc, self._ns = _fs_fast(spec.boundary_neg)

    def f(self, t: float) -> float:
        """The forcing f(tau) of Eq. 43."""
        return self.fm + _fourier_at(t, self._fw, self._fc, self._fs)

    def bpos(self, t: float, order: int = 0) -> float:
        """The positive-drive flank b_pos(tau) or its derivative of ``order``."""
        return (self.beta if order == 0 else 0.0) + _fourier_at(t, self._pw, self._pc, self._ps, order)

    def bneg(self, t: float, order: int = 0) -> float:
        """The negative-drive flank b_neg(tau) or its derivative of ``order``."""
        return (-self.beta if order == 0 else 0.0) + _fourier_at(t, self._nw, self._nc, self._ns, order)

    def force(self, t: float, b) -> float:  # noqa: ANN001
        """The contact force of the stuck state on flank ``b``: f - b'' - delta b'."""
        return self.f(t) - b(t, 2) - self.delta * b(t, 1)

    def rhs_free(self, t: float, y: np.ndarray) -> list[float]:
        return [y[1], self.f(t) - self.delta * y[1]]

    def rhs_pos(self, t: float, y: np.ndarray) -> list[float]:
        return [y[1], self.f(t) - self.delta * y[1] - self.kappa * (y[0] - self.bpos(t))
                - self.contact_damping * (y[1] - self.bpos(t, 1))]

    def rhs_neg(self, t: float, y: np.ndarray) -> list[float]:
        return [y[1], self.f(t) - self.delta * y[1] - self.kappa * (y[0] - self.bneg(t))
                - self.contact_damping * (y[1] - self.bneg(t, 1))]

    def ev_pos(self, t: float, y: np.ndarray) -> float:
        return y[0] - self.bpos(t)

    def ev_neg(self, t: float, y: np.ndarray) -> float:
        return y[0] - self.bneg(t)

    def ev_pos_d(self, t: float, y: np.ndarray) -> float:
        return y[1] - self.bpos(t, 1)

    def ev_neg_d(self, t: float, y: np.ndarray) -> float:
        return y[1] - self.bneg(t, 1)

    def impact_state(self, t: float, vrel: float, which: int) -> tuple[str, float, float, int]:
        """Region, x, x' and event kind after an impact (Eq. 50) on flank ``which`` (1 pos, 2 neg)."""
        b = self.bpos if which == 1 else self.bneg
        vpost = -self.spec.restitution * vrel
        R = self.force(t, b)
        if which == 1 and abs(vpost) <= self.spec.stick_velocity and R > 0.0:
            return "spos", b(t), b(t, 1), _core.EV_STICK_POS
        if which == 2 and abs(vpost) <= self.spec.stick_velocity and R < 0.0:
            return "sneg", b(t), b(t, 1), _core.EV_STICK_NEG
        return "free", b(t), b(t, 1) + vpost, _core.EV_IMPACT_POS if which == 1 else _core.EV_IMPACT_NEG

    def initial_state(self, t: float, x0: float | None, v0: float | None) -> tuple[str, np.ndarray]:
        """The region and state (x, x') at ``t``: in contact at the positive flank unless given."""
        bpos, bneg = self.bpos, self.bneg
        if x0 is None:
            if self.impact:
                return ("spos" if self.force(t, bpos) > 0 else "free"), np.array([bpos(t), bpos(t, 1)])
            return "pos", np.array([bpos(t) + self.fm / self.kappa, bpos(t, 1)])
        y = np.array([float(x0), float(v0)])
        if not self.impact:
            return ("pos" if y[0] > bpos(t) else ("neg" if y[0] < bneg(t) else "free")), y
        if y[0] >= bpos(t) and y[1] - bpos(t, 1) >= 0:
            reg, y0_, y1_, _ = self.impact_state(t, y[1] - bpos(t, 1), 1)
            return reg, np.array([y0_, y1_])
        if y[0] <= bneg(t) and y[1] - bneg(t, 1) <= 0:
            reg, y0_, y1_, _ = self.impact_state(t, y[1] - bneg(t, 1), 2)
            return reg, np.array([y0_, y1_])
        return "free", y


@dataclass
class _ReferencePath:
    """The integrated path: segments ``(tau_a, tau_b, dense output or flank, "ode" | "stuck")`` and events."""

    segments: list[tuple[float, float, object, str]] = field(default_factory=list)
    event_tau: list[float] = field(default_factory=list)
    event_kind: list[int] = field(default_factory=list)
    contact_loss_tau: list[float] = field(default_factory=list)
    n_rhs_evaluations: int = 0

    def event(self, tau: float, kind: int) -> None:
        self.event_tau.append(tau)
        self.event_kind.append(kind)


def _terminal_event(fun, dfun, direction: float, t0: float, y0: np.ndarray):  # noqa: ANN001, ANN202
    """A terminal ``solve_ivp`` event ``fun`` restarted at ``t0``.

    A restart on the boundary itself (g(t0) = 0) would re-detect t0 as the event: the deflated
    function g(t) / (t - t0) (-> g'(t0) = ``dfun`` at t0) has the same sign for t > t0 but no root
    at t0, so a short flight back to the same boundary is still found.
    """
    deflate = abs(fun(t0, y0)) < 1e-12

    def e(t: float, y: np.ndarray) -> float:
        if not deflate:
            return fun(t, y)
        if t - t0 <= 0.0:
            return dfun(t, y)
        return fun(t, y) / (t - t0)

    e.terminal = True
    e.direction = direction
    return e


def _stuck_until_loss(problem: _ReferenceProblem, path: _ReferencePath, reg: str, t: float, t_end: float,
                      dgrid: float) -> tuple[str, float, np.ndarray | None]:
    """Follow the stuck state ``reg`` from ``t`` until the contact force changes sign (or ``t_end``).

    Returns the next region, time and state (state None: the end was reached stuck).
    """
    from scipy.optimize import brentq

    b = problem.bpos if reg == "spos" else problem.bneg
    sgn = 1.0 if reg == "spos" else -1.0
    ta = t
    ga = sgn * problem.force(ta, b)
    t_loss = None
    while ta < t_end:
        tb = min(ta + dgrid, t_end)
        gb = sgn * problem.force(tb, b)
        if gb < 0.0:
            t_loss = brentq(lambda s: sgn * problem.force(s, b), ta, tb, xtol=1e-15, rtol=1e-15) if ga > 0 else ta
            break
        ta, ga = tb, gb
    path.segments.append((t, t_end if t_loss is None else t_loss, b, "stuck"))
    if t_loss is None:
        return reg, t, None
    t = t_loss
    if reg == "spos":
        path.contact_loss_tau.append(t)
        loss = problem.spec.loss_perturbation
        if loss is not None:
            y = np.array([problem.bpos(t) - loss[0], problem.bpos(t, 1) + loss[1]])
        else:
            y = np.array([problem.bpos(t), problem.bpos(t, 1)])
        path.event(t, _core.EV_LOSS_POS)
    else:
        y = np.array([problem.bneg(t), problem.bneg(t, 1)])
        path.event(t, _core.EV_LOSS_NEG)
    return "free", t, y


def _after_event(problem: _ReferenceProblem, path: _ReferencePath, reg: str, t: float, i: int,
                 ye: np.ndarray) -> tuple[str, np.ndarray]:
    """Region and state after event ``i`` of region ``reg`` at ``t`` (state ``ye`` at the event)."""
    if reg == "free":
        if problem.impact:
            if i == 0:
                reg, xa, va, kind = problem.impact_state(t, max(ye[1] - problem.bpos(t, 1), 0.0), 1)
            else:
                reg, xa, va, kind = problem.impact_state(t, min(ye[1] - problem.bneg(t, 1), 0.0), 2)
            y = np.array([xa, va])
        else:
            reg = "pos" if i == 0 else "neg"
            kind = _core.EV_ENTER_POS if i == 0 else _core.EV_ENTER_NEG
            y = np.array(ye, dtype=float)
    else:
        kind = _core.EV_LEAVE_POS if reg == "pos" else _core.EV_LEAVE_NEG
        if reg == "pos":
            path.contact_loss_tau.append(t)
        reg = "free"
        y = np.array(ye, dtype=float)
    path.event(t, kind)
    return reg, y


def _integrate_reference(problem: _ReferenceProblem, reg: str, y: np.ndarray, t: float, t_end: float,
                         n_periods: int, ivp_options: dict) -> _ReferencePath:
    """Integrate region by region with terminal events on the region boundaries, restarting at each."""
    from scipy.integrate import solve_ivp

    spec = problem.spec
    path = _ReferencePath()
    kmax = max(1, spec.forcing.highest_harmonic, 1 if spec.boundary_pos is None else spec.boundary_pos.highest_harmonic)
    dgrid = 1.0 / (64.0 * kmax)
    n_guard = 0
    while t < t_end - 1e-15:
        n_guard += 1
        if n_guard > 100_000 * max(1, n_periods):
            raise RuntimeError("reference solver: too many events")
        if reg in ("spos", "sneg"):
            reg, t, y = _stuck_until_loss(problem, path, reg, t, t_end, dgrid)
            if y is None:
                break
            continue
        if reg == "free":
            rhs = problem.rhs_free
            evs = [_terminal_event(problem.ev_pos, problem.ev_pos_d, 1.0, t, y),
                   _terminal_event(problem.ev_neg, problem.ev_neg_d, -1.0, t, y)]
        elif reg == "pos":
            rhs, evs = problem.rhs_pos, [_terminal_event(problem.ev_pos, problem.ev_pos_d, -1.0, t, y)]
        else:
            rhs, evs = problem.rhs_neg, [_terminal_event(problem.ev_neg, problem.ev_neg_d, 1.0, t, y)]
        sol = solve_ivp(rhs, (t, t_end), y, events=evs, dense_output=True, **ivp_options)
        path.n_rhs_evaluations += sol.nfev
        hit = [i for i, te in enumerate(sol.t_events) if te.size]
        if not hit:
            path.segments.append((t, t_end, sol.sol, "ode"))
            break
        i = min(hit, key=lambda i: sol.t_events[i][0])
        te = float(sol.t_events[i][0])
        path.segments.append((t, te, sol.sol, "ode"))
        t = te
        reg, y = _after_event(problem, path, reg, t, i, sol.y_events[i][0])
    return path


def _segment_eval(sg, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """x and x' of one path segment at the times ``tt``."""
    _, _, obj, kind = sg
    if kind == "stuck":
        return np.array([obj(s) for s in tt]), np.array([obj(s, 1) for s in tt])
    yy = obj(tt)
    return yy[0], yy[1]


def _period_minima(path: _ReferencePath, tau0: float, n_periods: int, st: np.ndarray,
                   grid_per_period: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-period minimum of x, far-flank flags, and the path at the sample times ``st``.

    The minima are searched on a grid of ``grid_per_period`` points per period refined at the sign
    changes of x' (``brentq``); a period boundary belongs to both adjacent periods.
    """
    from scipy.optimize import brentq

    sx = np.full(st.size, np.nan)
    sv = np.full(st.size, np.nan)
    minx = np.full(n_periods, np.inf)
    far = np.zeros(n_periods, dtype=bool)
    for te, k in zip(path.event_tau, path.event_kind):
        if k in (_core.EV_ENTER_NEG, _core.EV_IMPACT_NEG, _core.EV_STICK_NEG):
            p = int(math.floor(te - tau0))
            if 0 <= p < n_periods:
                far[p] = True
    for sg in path.segments:
        ta, tb = sg[0], sg[1]
        if tb <= ta:
            continue
        sel = (st >= ta) & (st <= tb)
        if np.any(sel):
            sx[sel], sv[sel] = _segment_eval(sg, st[sel])
        n = max(2, int(math.ceil((tb - ta) * grid_per_period)) + 1)
        tt = np.linspace(ta, tb, n)
        kb = np.arange(math.ceil(ta - tau0), math.floor(tb - tau0) + 1) + tau0
        tt = np.unique(np.concatenate([tt, kb[(kb >= ta) & (kb <= tb)]]))
        xx, vv = _segment_eval(sg, tt)
        cand_t = list(tt)
        cand_x = list(xx)
        for i in np.nonzero((vv[:-1] < 0) & (vv[1:] > 0))[0]:
            obj = sg[2]
            if sg[3] == "stuck":
                tm = brentq(lambda s, obj=obj: obj(s, 1), tt[i], tt[i + 1], xtol=1e-15)
                cand_x.append(obj(tm))
            else:
                tm = brentq(lambda s, obj=obj: obj(s)[1], tt[i], tt[i + 1], xtol=1e-15)
                cand_x.append(float(obj(tm)[0]))
            cand_t.append(tm)
        ct = np.asarray(cand_t)
        cx = np.asarray(cand_x)
        p = np.floor(ct - tau0 + 0.0).astype(int)
        for pp, xv, tv in zip(p, cx, ct):
            for q in (pp, pp - 1) if abs(tv - tau0 - pp) < 1e-12 else (pp,):
                if 0 <= q < n_periods and xv < minx[q]:
                    minx[q] = xv
    return minx, far, sx, sv
