"""The simulated rig: the two-shaft physics that integration and hidden-effect tests measure.

This is the "truth" of a simulated rig, not the analysis model.  It is a two-degree-of-freedom
generalisation of the seed's model (Section 3, Eqs. 25-31): the drive shaft is a real inertia
driven by the motor torque (not a prescribed displacement), the driven shaft is Eq. 25 with
the mesh force written as a torque on the relative shaft angle, the contact boundary carries
the eccentricity sinusoid of Eq. 7 (from :func:`geometry.eccentricity_ste`) and optional
tooth errors, and both shafts are read through quantising encoders.  See
``docs/simulated_rig.md`` for every equation, parameter and hidden effect.

States (SI, angles positive in the direction of gross rotation)::

    J1 theta1'' = tau_m + w(t) - T                                     (drive shaft)
    I  theta2'' = T - c theta2' - F_c tanh(theta2' / 0.01) + m g E2 cos(theta2 + Psi)   (Eq. 25)

Mesh torque T on the driven gear (positive drives it forward), q = theta1 - theta2::

    s_pos(theta1) = a sin(theta1 + d) + g_pos(theta1)      (Eq. 7 / r_b, plus tooth errors)
    s_neg(theta1) = a sin(theta1 + d) + g_neg(theta1)
    g_p = q - s_pos - beta   > 0:  T = max(0,  k g_p + c_c g_p')              (Eqs. 28-29)
    g_n = -q + s_neg - beta  > 0:  T = min(0, -(k g_n + c_c g_n'))
    otherwise T = 0 (free flight inside the backlash)

Integration: classical RK4 with a fixed substep (default 10 per 1 ms control period, more
if the friction regularisation or the contact mode would need them: ``lambda h <= 0.5``),
the motor torque held constant over the control period (zero-order hold, as the servo
amplifier does).  RK4 is explicit and fourth order on the smooth pieces; at the contact
kinks it is first order in the substep locally, which the convergence test measures.

Hidden effects (``params.SimulatedEffects``, all off by default) are described in
:data:`EFFECTS_DOC` and the docs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np

from .errors import BadInputError
from .geometry import eccentricity_ste
from .motion import RunSchedule
from .params import DriveParameters, RigConfig
from .servo import pd_step

__all__ = [
    "RigSimError",
    "RigReading",
    "RunRecord",
    "RigSimulator",
    "TruthParameters",
    "truth_parameters",
    "tooth_error_profile",
    "evaluate_profile",
    "simulate_run",
    "closed_loop_response",
    "pd_step_compiled",
    "servo_sequence_compiled",
    "FRICTION_VELOCITY_SCALE_RAD_PER_S",
]

TWO_PI = 2.0 * math.pi
FRICTION_VELOCITY_SCALE_RAD_PER_S = 0.01
_TABLE_POINTS = 4096  # per revolution; cubic Hermite on g and g' (error ~1e-7 relative for K = 58)
_MOD_HARMONICS = 3  # amplitude modulation of the mesh-frequency profile errors: sidebands +-1..3 /rev
_PITCH_SHARE = 0.5  # share of the tooth error variance in the pitch (2..z-1 /rev) part

EFFECTS_DOC = """
tooth_error_rms_rad       extra static transmission error on both flanks (independent profiles)
coulomb_friction_nm       F_c tanh(omega2 / 0.01 rad/s) opposing the driven shaft's rotation
actual_damping_nms_per_rad the true viscous damping c (the rig file keeps its nominal value)
servo_bandwidth_hz        true drive inertia J1 = J_nom (f_tuned / f_bw)^2, f_tuned = sqrt(Kp/J_nom)/2pi;
                          the servo's feedforward keeps J_nom, so the drive lags/overshoots its command
drive_cogging_torque_nm   T_cog sin(N theta1) on the drive shaft, N = drive_cogging_order: harmonic
                          distortion of the drive motion at N per revolution (the servo resists it with Kp)
servo_delay_s             the drive's fluctuation follows its command this late (a pure lag)
actual_backlash_rad       the true full backlash (the rig file keeps its nominal value)
driven_torque_ripple_nm   R sin(n theta2) on the driven shaft, n = driven_torque_ripple_order (per revolution
                          of the driven shaft; a cogging or bearing-race torque no candidate models)
"""


class RigSimError(BadInputError, ValueError):
    """The simulated rig cannot be built or driven: names the field and the value."""

    def __init__(self, field_name: str, value: object, reason: str) -> None:
        super().__init__("simulated rig", field_name, value, reason)


# ----------------------------------------------------------------------------------------
# Tooth error profile
# ----------------------------------------------------------------------------------------
def _flank_index(flank: object) -> int:
    if isinstance(flank, str):
        key = flank.strip().lower()
        if key in ("pos", "positive", "+"):
            return 0
        if key in ("neg", "negative", "-"):
            return 1
    elif isinstance(flank, int | np.integer) and not isinstance(flank, bool) and flank in (1, -1):
        return 0 if flank == 1 else 1
    raise RigSimError("flank", flank, "expected 'pos' or 'neg' (or +1 / -1)")


def tooth_error_profile(
    teeth: int, rms_rad: float, seed: int, flank: str | int = "pos"
) -> tuple[np.ndarray, np.ndarray]:
    """Fourier coefficients, in theta1, of a tooth-error static transmission error profile.

    ``g(theta1) = sum_k cos[k] cos(k theta1) + sin[k] sin(k theta1)``, ``k = 0..K-1`` with
    ``K = 3 teeth + 4``.  Two parts, each from per-tooth random numbers of a generator
    seeded by ``(seed, flank)``:

    * pitch errors: a random offset ``p_j`` per tooth ``j``, each spread by a smooth kernel
      ``b(theta) = sum_k cos^2(pi k / 2z) cos(k theta)`` centred on the tooth; the sum keeps the
      harmonics ``2..z-1`` (coefficient ``cos^2(pi k/2z) Re{P_k e^{ik theta}}``, ``P = DFT(p)``);
    * profile errors at the mesh frequency: a random per-tooth profile shape with
      harmonics ``z, 2z, 3z`` (amplitudes falling 1 : 1/2 : 1/4), amplitude-modulated across
      the teeth by ``1 + 0.5 n_j`` (per-tooth random) band-limited to 1..3 /rev, i.e. the
      sidebands ``h z +- 1..3``.

    The two parts share the variance equally; the total is scaled so that the RMS over one
    revolution is exactly ``rms_rad``.  No mean (k = 0) and no 1/rev (k = 1) component.

    Parameters
    ----------
    teeth : int
        Teeth per gear z (>= 6).
    rms_rad : float
        RMS over one revolution [rad] (>= 0).
    seed : int
        Seed of the profile (``effects.tooth_error_seed``).
    flank : {'pos', 'neg'} or {+1, -1}
        Which flank; the two flanks have independent profiles.

    Returns
    -------
    (cos, sin) : tuple of ndarray, shape (K,)
        Coefficients [rad] of ``cos(k theta1)`` and ``sin(k theta1)``.
    """
    fl = _flank_index(flank)
    z = int(teeth)
    if z < 6:
        raise RigSimError("teeth", teeth, "at least 6 teeth")
    if not (math.isfinite(rms_rad) and rms_rad >= 0.0):
        raise RigSimError("tooth_error_rms_rad", rms_rad, "must be finite and >= 0")
    kmax = 3 * z + _MOD_HARMONICS
    n_grid = 1 << int(math.ceil(math.log2(4 * (kmax + 1))))
    rng = np.random.default_rng([int(seed), fl, 0x7007])
    # pitch part
    p = rng.standard_normal(z)
    p -= p.mean()
    big_p = np.fft.fft(p)
    pitch = np.zeros(kmax + 1, dtype=complex)
    kk = np.arange(2, z)
    pitch[kk] = np.cos(0.5 * math.pi * kk / z) ** 2 * big_p[kk % z]
    # profile part: shape x modulation, evaluated on a grid and transformed (band-limited, exact)
    theta = TWO_PI * np.arange(n_grid) / n_grid
    shape_c = (rng.standard_normal(3) + 1j * rng.standard_normal(3)) * np.array([1.0, 0.5, 0.25])
    shape = np.zeros(n_grid)
    for h in range(3):
        shape += np.real(shape_c[h] * np.exp(1j * (h + 1) * z * theta))
    amp_j = 1.0 + 0.5 * rng.standard_normal(z)
    big_a = np.fft.fft(amp_j) / z
    modulation = np.full(n_grid, big_a[0].real)
    for m in range(1, _MOD_HARMONICS + 1):
        modulation += 2.0 * np.real(big_a[m] * np.exp(1j * m * theta))
    prof_spec = np.fft.rfft(shape * modulation) / n_grid
    profile = np.zeros(kmax + 1, dtype=complex)
    profile[1:] = 2.0 * prof_spec[1 : kmax + 1]  # f = sum_k Re{2 F_k e^{ik theta}} (rfft convention)
    profile[:2] = 0.0

    def rms(c: np.ndarray) -> float:
        return math.sqrt(0.5 * float(np.sum(np.abs(c) ** 2)))

    total = math.sqrt(_PITCH_SHARE) * pitch / max(rms(pitch), 1e-300) + math.sqrt(1 - _PITCH_SHARE) * profile / max(
        rms(profile), 1e-300
    )
    band = np.zeros(kmax + 1, dtype=bool)
    band[2:z] = True
    for h in range(1, 4):
        band[max(h * z - _MOD_HARMONICS, 0) : h * z + _MOD_HARMONICS + 1] = True
    band[:2] = False
    total[~band] = 0.0  # remove the grid transform's round-off outside the construction's band
    total *= rms_rad / max(rms(total), 1e-300)
    # Re{C e^{ik theta}} = Re C cos(k theta) - Im C sin(k theta)
    cos_c = np.real(total)
    sin_c = -np.imag(total)
    return cos_c.astype(float), sin_c.astype(float)


def evaluate_profile(cos_c: np.ndarray, sin_c: np.ndarray, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Value [rad] and derivative d/dtheta1 [rad/rad] of a Fourier profile at theta_rad."""
    th = np.asarray(theta_rad, dtype=float)
    k = np.arange(len(cos_c))
    arg = np.multiply.outer(th, k)
    c, s = np.cos(arg), np.sin(arg)
    val = c @ cos_c + s @ sin_c
    der = (-s * k) @ cos_c + (c * k) @ sin_c
    return val, der


def _profile_table(cos_c: np.ndarray, sin_c: np.ndarray) -> np.ndarray:
    theta = TWO_PI * np.arange(_TABLE_POINTS + 1) / _TABLE_POINTS
    val, der = evaluate_profile(cos_c, sin_c, theta)
    tab = np.empty((_TABLE_POINTS + 1, 2))
    tab[:, 0] = val
    tab[:, 1] = der
    tab[-1] = tab[0]
    return tab


# ----------------------------------------------------------------------------------------
# Truth parameters
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthParameters:
    """What the simulated rig really is (rig file + hidden effects), SI units."""

    drive_inertia_kgm2: float  # J1 (scaled by the servo-bandwidth effect)
    driven_inertia_kgm2: float  # I
    damping_nms_per_rad: float  # c (actual)
    contact_stiffness_nm_per_rad: float  # k
    contact_damping_nms_per_rad: float  # c_c
    half_backlash_rad: float  # beta
    ste_amplitude_rad: float  # a (Eq. 7 / r_b)
    ste_phase_rad: float  # d (Eq. 3)
    coulomb_friction_nm: float  # F_c
    gravity_torque_nm: float  # m g E2
    alignment_rad: float  # Psi
    tooth_error_rms_rad: float
    nominal_loop_bandwidth_hz: float  # f_tuned = sqrt(Kp / J_nom) / 2 pi
    cogging_torque_nm: float = 0.0  # T_cog of T_cog sin(N theta1) on the drive shaft
    cogging_order: int = 2  # N
    driven_torque_ripple_nm: float = 0.0  # R of R sin(n theta2)
    driven_torque_ripple_order: int = 3  # n

    def as_array(self, tooth_bound_rad: float) -> np.ndarray:
        return np.array(
            [
                1.0 / self.drive_inertia_kgm2,
                1.0 / self.driven_inertia_kgm2,
                self.damping_nms_per_rad,
                self.contact_stiffness_nm_per_rad,
                self.contact_damping_nms_per_rad,
                self.half_backlash_rad,
                self.ste_amplitude_rad,
                self.ste_phase_rad,
                self.coulomb_friction_nm,
                self.gravity_torque_nm,
                self.alignment_rad,
                1.0 if self.tooth_error_rms_rad > 0.0 else 0.0,
                tooth_bound_rad,
                self.cogging_torque_nm,
                float(self.cogging_order),
                self.driven_torque_ripple_nm,
                float(self.driven_torque_ripple_order),
            ]
        )


def truth_parameters(config: RigConfig) -> TruthParameters:
    """Combine the rig file's nominal values with the hidden effects into the true plant."""
    rig, model, drive, eff = config.rig, config.model, config.drive, config.effects
    if rig.alignment_rad is None:
        raise RigSimError("rig.alignment_rad", None, "the simulated rig needs a concrete alignment Psi")
    amp, phase = eccentricity_ste(rig)
    j_nom = drive.drive_inertia_kgm2
    f_tuned = math.sqrt(drive.servo_kp_nm_per_rad / j_nom) / TWO_PI
    j1 = j_nom
    if eff.servo_bandwidth_hz is not None:
        if f_tuned <= 0.0:
            raise RigSimError("drive.servo_kp_nm_per_rad", drive.servo_kp_nm_per_rad, "servo_bandwidth_hz needs Kp > 0")
        j1 = j_nom * (f_tuned / eff.servo_bandwidth_hz) ** 2
    c = rig.damping_nms_per_rad if eff.actual_damping_nms_per_rad is None else eff.actual_damping_nms_per_rad
    return TruthParameters(
        drive_inertia_kgm2=j1,
        driven_inertia_kgm2=rig.driven_inertia_kgm2,
        damping_nms_per_rad=c,
        contact_stiffness_nm_per_rad=model.contact_stiffness_nm_per_rad,
        contact_damping_nms_per_rad=model.contact_damping_nms_per_rad,
        half_backlash_rad=0.5 * (rig.backlash_rad if eff.actual_backlash_rad is None else eff.actual_backlash_rad),
        ste_amplitude_rad=amp,
        ste_phase_rad=phase,
        coulomb_friction_nm=eff.coulomb_friction_nm,
        gravity_torque_nm=rig.driven_mass_kg * model.gravity_m_per_s2 * rig.eccentricity_driven_m,
        alignment_rad=float(rig.alignment_rad),
        tooth_error_rms_rad=eff.tooth_error_rms_rad,
        nominal_loop_bandwidth_hz=f_tuned,
        cogging_torque_nm=eff.drive_cogging_torque_nm,
        cogging_order=eff.drive_cogging_order,
        driven_torque_ripple_nm=eff.driven_torque_ripple_nm,
        driven_torque_ripple_order=eff.driven_torque_ripple_order,
    )


def _substeps_needed(tp: TruthParameters, control_period_s: float, requested: int) -> int:
    inv_m = 1.0 / tp.drive_inertia_kgm2 + 1.0 / tp.driven_inertia_kgm2
    rates = [
        math.sqrt(tp.contact_stiffness_nm_per_rad * inv_m),
        tp.contact_damping_nms_per_rad * inv_m,
        tp.coulomb_friction_nm / (FRICTION_VELOCITY_SCALE_RAD_PER_S * tp.driven_inertia_kgm2),
    ]
    return max(int(requested), int(math.ceil(max(rates) * control_period_s / 0.5)))


# ----------------------------------------------------------------------------------------
# Compiled core
# ----------------------------------------------------------------------------------------
pd_step_compiled = numba.njit(cache=True, nogil=True)(pd_step)


@numba.njit(cache=True, nogil=True)
def _eval_table(theta: float, tab: np.ndarray) -> tuple[float, float]:
    n = tab.shape[0] - 1
    hstep = TWO_PI / n
    u = theta / hstep
    fl = math.floor(u)
    f = u - fl
    i = int(fl) % n
    g0 = tab[i, 0]
    g1 = tab[i + 1, 0]
    d0 = tab[i, 1] * hstep
    d1 = tab[i + 1, 1] * hstep
    f2 = f * f
    f3 = f2 * f
    val = (2 * f3 - 3 * f2 + 1) * g0 + (f3 - 2 * f2 + f) * d0 + (-2 * f3 + 3 * f2) * g1 + (f3 - f2) * d1
    der = ((6 * f2 - 6 * f) * g0 + (3 * f2 - 4 * f + 1) * d0 + (-6 * f2 + 6 * f) * g1 + (3 * f2 - 2 * f) * d1) / hstep
    return val, der


@numba.njit(cache=True, nogil=True, inline="always")
def _sincos_shift(s0: float, c0: float, delta: float) -> tuple[float, float]:
    """sin(x + delta), cos(x + delta) from s0 = sin x, c0 = cos x (Taylor to delta^9 for small delta)."""
    if abs(delta) > 0.05:
        return s0 * math.cos(delta) + c0 * math.sin(delta), c0 * math.cos(delta) - s0 * math.sin(delta)
    d2 = delta * delta
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 / 40320.0)))
    sd = delta * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0 - d2 / 362880.0))))
    return s0 * cd + c0 * sd, c0 * cd - s0 * sd


@numba.njit(cache=True, nogil=True, inline="always")
def _rhs(th1, w1, th2, w2, tm, p, tab_pos, tab_neg, s1b, c1b, d1, s2b, c2b, d2):
    """Derivatives of (theta1, omega1, theta2, omega2).

    ``s1b, c1b`` are sin/cos(theta1_base + d) and ``d1 = theta1 - theta1_base`` (likewise
    ``s2b, c2b, d2`` for theta2 + Psi), so the trigonometry costs two polynomial shifts.
    """
    inv_j1 = p[0]
    inv_i = p[1]
    c = p[2]
    k = p[3]
    cc = p[4]
    beta = p[5]
    a = p[6]
    fc = p[8]
    mge = p[9]
    tooth = p[11] > 0.0
    bound = p[12]
    if p[13] != 0.0:  # cogging torque of the drive motor, a function of the drive angle
        tm = tm + p[13] * math.sin(p[14] * th1)
    sn1, cs1 = _sincos_shift(s1b, c1b, d1)
    sa = a * sn1
    dsa = a * cs1
    q = th1 - th2
    dq = w1 - w2
    sp = sa
    dsp = dsa
    if tooth:
        g, dg = _eval_table(th1, tab_pos)
        sp += g
        dsp += dg
    torque = 0.0
    xp = q - sp - beta
    if xp > 0.0:
        torque = k * xp + cc * (dq - dsp * w1)
        if torque < 0.0:
            torque = 0.0
    elif -q + sa + bound - beta > 0.0:
        sn = sa
        dsn = dsa
        if tooth:
            g, dg = _eval_table(th1, tab_neg)
            sn += g
            dsn += dg
        xn = -q + sn - beta
        if xn > 0.0:
            torque = -(k * xn + cc * (-dq + dsn * w1))
            if torque > 0.0:
                torque = 0.0
    fr = 0.0
    if fc > 0.0:
        fr = fc * math.tanh(w2 * (1.0 / FRICTION_VELOCITY_SCALE_RAD_PER_S))
    grav = 0.0
    if mge != 0.0:
        sn2, cs2 = _sincos_shift(s2b, c2b, d2)
        grav = mge * cs2
    if p[15] != 0.0:
        grav += p[15] * math.sin(p[16] * th2)
    return w1, (tm - torque) * inv_j1, w2, (torque - c * w2 - fr + grav) * inv_i


@numba.njit(cache=True, nogil=True)
def _advance(y, tm, n_sub, h, p, tab_pos, tab_neg):
    """RK4 over n_sub substeps of h [s] with the motor torque tm [N m] held (ZOH)."""
    b1 = y[0]
    b2 = y[2]
    s1b = math.sin(b1 + p[7])
    c1b = math.cos(b1 + p[7])
    s2b = math.sin(b2 + p[10])
    c2b = math.cos(b2 + p[10])
    hh = 0.5 * h
    for _ in range(n_sub):
        y0 = y[0]
        y1 = y[1]
        y2 = y[2]
        y3 = y[3]
        e1 = y0 - b1
        e2 = y2 - b2
        a0, a1, a2, a3 = _rhs(y0, y1, y2, y3, tm, p, tab_pos, tab_neg, s1b, c1b, e1, s2b, c2b, e2)
        k0 = hh * a0
        k2 = hh * a2
        bb0, bb1, bb2, bb3 = _rhs(
            y0 + k0, y1 + hh * a1, y2 + k2, y3 + hh * a3, tm, p, tab_pos, tab_neg, s1b, c1b, e1 + k0, s2b, c2b, e2 + k2
        )
        k0 = hh * bb0
        k2 = hh * bb2
        cc0, cc1, cc2, cc3 = _rhs(
            y0 + k0,
            y1 + hh * bb1,
            y2 + k2,
            y3 + hh * bb3,
            tm,
            p,
            tab_pos,
            tab_neg,
            s1b,
            c1b,
            e1 + k0,
            s2b,
            c2b,
            e2 + k2,
        )
        k0 = h * cc0
        k2 = h * cc2
        dd0, dd1, dd2, dd3 = _rhs(
            y0 + k0, y1 + h * cc1, y2 + k2, y3 + h * cc3, tm, p, tab_pos, tab_neg, s1b, c1b, e1 + k0, s2b, c2b, e2 + k2
        )
        y[0] = y0 + h / 6.0 * (a0 + 2.0 * bb0 + 2.0 * cc0 + dd0)
        y[1] = y1 + h / 6.0 * (a1 + 2.0 * bb1 + 2.0 * cc1 + dd1)
        y[2] = y2 + h / 6.0 * (a2 + 2.0 * bb2 + 2.0 * cc2 + dd2)
        y[3] = y3 + h / 6.0 * (a3 + 2.0 * bb3 + 2.0 * cc3 + dd3)


@numba.njit(cache=True, nogil=True)
def _run_kernel(
    y,
    n,
    n_sub,
    dt,
    p,
    tab_pos,
    tab_neg,
    noise,
    sp_a,
    sp_v,
    sp_acc,
    res1,
    res2,
    kp,
    kd,
    jff,
    cff,
    lim,
    fv,
    out_c1,
    out_c2,
    out_tq,
    out_th1,
    out_th2,
):
    prev = 0.0
    vf = 0.0
    n_sat = 0
    h = dt / n_sub
    for i in range(n):
        c1 = math.floor(y[0] / res1)
        c2 = math.floor(y[2] / res2)
        out_c1[i] = np.int64(c1)
        out_c2[i] = np.int64(c2)
        out_th1[i] = y[0]
        out_th2[i] = y[2]
        ang = c1 * res1
        tq, u, err, vf, sat = pd_step_compiled(
            prev, vf, i == 0, ang, sp_a[i], sp_v[i], sp_acc[i], dt, kp, kd, jff, cff, lim, fv
        )
        if sat:
            n_sat += 1
        prev = ang
        out_tq[i] = tq
        if i < n - 1:
            _advance(y, tq + noise[i], n_sub, h, p, tab_pos, tab_neg)
    return n_sat


@numba.njit(cache=True, nogil=True)
def _servo_sequence(angle, sp_a, sp_v, sp_acc, dt, kp, kd, jff, cff, lim, fv, out):
    prev = 0.0
    vf = 0.0
    for i in range(angle.shape[0]):
        tq, u, err, vf, sat = pd_step_compiled(
            prev, vf, i == 0, angle[i], sp_a[i], sp_v[i], sp_acc[i], dt, kp, kd, jff, cff, lim, fv
        )
        prev = angle[i]
        out[i] = tq


def servo_sequence_compiled(
    drive: DriveParameters,
    feedforward_inertia_kgm2: float,
    feedforward_damping_nms_per_rad: float,
    dt_s: float,
    encoder_angle_rad: np.ndarray,
    sp_angle_rad: np.ndarray,
    sp_velocity_rad_per_s: np.ndarray,
    sp_acceleration_rad_per_s2: np.ndarray,
) -> np.ndarray:
    """Torques [N m] of the compiled PD law on a uniformly sampled sequence (for twin tests)."""
    out = np.empty(len(encoder_angle_rad))
    _servo_sequence(
        np.ascontiguousarray(encoder_angle_rad, dtype=float),
        np.ascontiguousarray(sp_angle_rad, dtype=float),
        np.ascontiguousarray(sp_velocity_rad_per_s, dtype=float),
        np.ascontiguousarray(sp_acceleration_rad_per_s2, dtype=float),
        float(dt_s),
        drive.servo_kp_nm_per_rad,
        drive.servo_kd_nms_per_rad,
        float(feedforward_inertia_kgm2),
        float(feedforward_damping_nms_per_rad),
        drive.torque_limit_nm,
        drive.velocity_filter_hz,
        out,
    )
    return out


# ----------------------------------------------------------------------------------------
# Python API
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigReading:
    """One encoder sample: time [s], counts of both shafts (int64), hardware stamp [ns]."""

    time_s: float
    counts_drive: int
    counts_driven: int
    hardware_stamp_ns: int


class _Plant:
    """Shared set-up of the truth plant (parameters array, tooth tables, substeps)."""

    def __init__(self, config: RigConfig, substeps: int) -> None:
        if int(substeps) < 1:
            raise RigSimError("substeps", substeps, "at least 1 substep per control period")
        self.config = config
        self.truth = truth_parameters(config)
        eff = config.effects
        if eff.tooth_error_rms_rad > 0.0:
            self.profile_pos = tooth_error_profile(
                config.rig.teeth, eff.tooth_error_rms_rad, eff.tooth_error_seed, "pos"
            )
            self.profile_neg = tooth_error_profile(
                config.rig.teeth, eff.tooth_error_rms_rad, eff.tooth_error_seed, "neg"
            )
            self.tab_pos = _profile_table(*self.profile_pos)
            self.tab_neg = _profile_table(*self.profile_neg)
            bound = float(np.sum(np.abs(self.profile_neg[0])) + np.sum(np.abs(self.profile_neg[1])))
        else:
            self.profile_pos = self.profile_neg = None
            self.tab_pos = self.tab_neg = np.zeros((2, 2))
            bound = 0.0
        self.p = self.truth.as_array(bound)
        self.control_period_s = 1.0 / config.drive.control_rate_hz
        self.substeps = _substeps_needed(self.truth, self.control_period_s, substeps)
        self.res_rad = config.rig.encoder_resolution_rad

    def ste_pos(self, theta1_rad: float) -> tuple[float, float]:
        """s_pos and ds_pos/dtheta1 at theta1 (eccentricity sinusoid plus tooth errors)."""
        tp = self.truth
        s = tp.ste_amplitude_rad * math.sin(theta1_rad + tp.ste_phase_rad)
        ds = tp.ste_amplitude_rad * math.cos(theta1_rad + tp.ste_phase_rad)
        if self.profile_pos is not None:
            g, dg = _eval_table(float(theta1_rad), self.tab_pos)
            s += g
            ds += dg
        return s, ds

    def contact_state(self, theta1_rad: float, omega1_rad_per_s: float, in_contact: bool) -> np.ndarray:
        tp = self.truth
        s, ds = self.ste_pos(theta1_rad)
        w2 = omega1_rad_per_s * (1.0 - ds)
        if in_contact:
            load = (
                tp.damping_nms_per_rad * w2
                + tp.coulomb_friction_nm * math.tanh(w2 / FRICTION_VELOCITY_SCALE_RAD_PER_S)
                - tp.gravity_torque_nm * math.cos(theta1_rad - tp.half_backlash_rad - s + tp.alignment_rad)
                - tp.driven_torque_ripple_nm * math.sin(tp.driven_torque_ripple_order * (theta1_rad - tp.half_backlash_rad))
            )
            deflection = max(load, 0.0) / tp.contact_stiffness_nm_per_rad
            th2 = theta1_rad - tp.half_backlash_rad - s - deflection
        else:
            th2 = theta1_rad - s
            w2 = omega1_rad_per_s
        return np.array([float(theta1_rad), float(omega1_rad_per_s), th2, w2])


class RigSimulator:
    """The simulated rig, one control period at a time (for the UDP simulated-rig process).

    Parameters
    ----------
    config : RigConfig
        Rig file (nominal values) and hidden effects.
    seed : int, optional
        Seed of the motor torque noise (default ``config.noise.seed``).
    substeps : int, optional
        RK4 substeps per control period (default 10; raised automatically if needed).
    """

    def __init__(self, config: RigConfig, seed: int | None = None, substeps: int = 10) -> None:
        self._plant = _Plant(config, substeps)
        self.config = config
        self.control_period_s = self._plant.control_period_s
        self.substeps = self._plant.substeps
        self.truth = self._plant.truth
        self._seed = config.noise.seed if seed is None else int(seed)
        self.reset()

    def reset(self, theta1_rad: float = 0.0, omega1: float = 0.0, in_contact: bool = True) -> RigReading:
        """Restart at time 0 with the drive at theta1_rad [rad], omega1 [rad/s].

        With ``in_contact`` the driven gear sits on the positive-drive flank (static
        deflection of its load included), else in the middle of the backlash; its velocity
        follows the contact kinematics.  Re-seeds the torque noise.
        """
        for name, v in (("theta1_rad", theta1_rad), ("omega1", omega1)):
            if not math.isfinite(v):
                raise RigSimError(name, v, "must be finite")
        self._y = self._plant.contact_state(theta1_rad, omega1, in_contact)
        self._step_index = 0
        self._rng = np.random.default_rng(self._seed)
        return self.reading()

    @property
    def time_s(self) -> float:
        return self._step_index * self.control_period_s

    @property
    def state(self) -> tuple[float, float, float, float]:
        """True (unquantised) state (theta1 [rad], omega1 [rad/s], theta2 [rad], omega2 [rad/s])."""
        return float(self._y[0]), float(self._y[1]), float(self._y[2]), float(self._y[3])

    def set_state(self, theta1_rad: float, omega1: float, theta2_rad: float, omega2: float) -> None:
        """Set the true state [rad, rad/s, rad, rad/s] (tests, run-down experiments)."""
        for name, v in (("theta1_rad", theta1_rad), ("omega1", omega1), ("theta2_rad", theta2_rad), ("omega2", omega2)):
            if not math.isfinite(v):
                raise RigSimError(name, v, "must be finite")
        self._y = np.array([float(theta1_rad), float(omega1), float(theta2_rad), float(omega2)])

    def reading(self) -> RigReading:
        """The encoder sample of the current state (counts = floor(angle / resolution))."""
        res = self._plant.res_rad
        t = self.time_s
        return RigReading(t, int(math.floor(self._y[0] / res)), int(math.floor(self._y[2] / res)), int(round(t * 1e9)))

    def step(self, torque_command_nm: float) -> RigReading:
        """Apply the motor torque [N m] for one control period (ZOH, clipped to the motor limit).

        Returns the encoder sample at the end of the period.
        """
        if not math.isfinite(torque_command_nm):
            raise RigSimError("torque_command_nm", torque_command_nm, "must be finite")
        lim = self.config.drive.torque_limit_nm
        tm = min(max(float(torque_command_nm), -lim), lim)
        tm += self.config.noise.torque_noise_nm * float(self._rng.standard_normal())
        pl = self._plant
        _advance(self._y, tm, pl.substeps, self.control_period_s / pl.substeps, pl.p, pl.tab_pos, pl.tab_neg)
        self._step_index += 1
        return self.reading()


@dataclass(frozen=True)
class RunRecord:
    """One simulated run sampled at the control rate (sample i at t = i / control_rate_hz).

    Attributes
    ----------
    time_s : ndarray
    drive_angle_rad, driven_angle_rad : ndarray
        Quantised encoder angles, counts * resolution [rad].
    counts_drive, counts_driven : ndarray of int64
    commanded_angle_rad : ndarray
        theta_1 of Eq. 1 [rad].
    torque_nm : ndarray
        Servo torque command (before the noise) [N m].
    true_drive_angle_rad, true_driven_angle_rad : ndarray
        Unquantised truth [rad] (for tests only; never written to a run-set).
    eps_now_rad, segment : ndarray
    saturated_samples : int
    substeps : int
    """

    run_id: str
    time_s: np.ndarray
    drive_angle_rad: np.ndarray
    driven_angle_rad: np.ndarray
    counts_drive: np.ndarray
    counts_driven: np.ndarray
    commanded_angle_rad: np.ndarray
    torque_nm: np.ndarray
    true_drive_angle_rad: np.ndarray
    true_driven_angle_rad: np.ndarray
    eps_now_rad: np.ndarray
    segment: np.ndarray
    saturated_samples: int
    substeps: int


def simulate_run(
    config: RigConfig,
    schedule: RunSchedule,
    *,
    feedforward_inertia_kgm2: float | None = None,
    feedforward_damping_nms_per_rad: float | None = None,
    seed: int | None = None,
    substeps: int = 10,
) -> RunRecord:
    """Run one schedule through the PD servo and the plant, all in compiled code.

    The setpoint of Eq. 1 is evaluated (vectorised, it does not depend on the state) for
    every control sample, then one numba kernel runs encoder -> PD law (the compiled twin of
    :func:`servo.pd_step`) -> ZOH torque + noise -> RK4 substeps.  The run starts in steady
    rotation on the positive-drive flank (or from rest if the schedule has a spin-up).

    Parameters
    ----------
    config : RigConfig
    schedule : RunSchedule
    feedforward_inertia_kgm2, feedforward_damping_nms_per_rad : float, optional
        Servo feedforward; default :func:`servo.nominal_feedforward` (nominal drive + driven
        inertia, nominal rig-file damping).
    seed : int, optional
        Torque noise seed (default ``config.noise.seed``).
    substeps : int
        RK4 substeps per control period (default 10, raised automatically if needed).

    Returns
    -------
    RunRecord
    """
    from .servo import nominal_feedforward

    plant = _Plant(config, substeps)
    jff_default, cff_default = nominal_feedforward(config)
    jff = jff_default if feedforward_inertia_kgm2 is None else float(feedforward_inertia_kgm2)
    cff = cff_default if feedforward_damping_nms_per_rad is None else float(feedforward_damping_nms_per_rad)
    dt = plant.control_period_s
    n = int(round(schedule.end_s / dt)) + 1
    t = np.arange(n) * dt
    sp = schedule.setpoint(t)
    sp_servo = _delayed_setpoint(schedule, t, config.effects.servo_delay_s)
    sp_a = np.ascontiguousarray(sp_servo.angle_rad, dtype=float)
    sp_v = np.ascontiguousarray(sp_servo.velocity_rad_per_s, dtype=float)
    sp_acc = np.ascontiguousarray(sp_servo.acceleration_rad_per_s2, dtype=float)
    if schedule.spinup_s > 0.0:
        y = plant.contact_state(0.0, 0.0, True)
    else:
        y = plant.contact_state(float(sp_a[0]), float(sp_v[0]), True)
    rng = np.random.default_rng(config.noise.seed if seed is None else int(seed))
    noise = config.noise.torque_noise_nm * rng.standard_normal(n)
    c1 = np.empty(n, dtype=np.int64)
    c2 = np.empty(n, dtype=np.int64)
    tq = np.empty(n)
    th1 = np.empty(n)
    th2 = np.empty(n)
    d = config.drive
    res = plant.res_rad
    n_sat = _run_kernel(
        y,
        n,
        plant.substeps,
        dt,
        plant.p,
        plant.tab_pos,
        plant.tab_neg,
        noise,
        sp_a,
        sp_v,
        sp_acc,
        res,
        res,
        d.servo_kp_nm_per_rad,
        d.servo_kd_nms_per_rad,
        jff,
        cff,
        d.torque_limit_nm,
        d.velocity_filter_hz,
        c1,
        c2,
        tq,
        th1,
        th2,
    )
    return RunRecord(
        run_id=schedule.run_id,
        time_s=t,
        drive_angle_rad=c1 * res,
        driven_angle_rad=c2 * res,
        counts_drive=c1,
        counts_driven=c2,
        commanded_angle_rad=np.asarray(sp.angle_rad, dtype=float),
        torque_nm=tq,
        true_drive_angle_rad=th1,
        true_driven_angle_rad=th2,
        eps_now_rad=np.asarray(sp.eps_now_rad),
        segment=np.asarray(sp.segment),
        saturated_samples=int(n_sat),
        substeps=plant.substeps,
    )


def _delayed_setpoint(schedule: RunSchedule, t_s: np.ndarray, delay_s: float):
    """The setpoint the servo follows under ``servo_delay_s``: the gross rotation on time, the
    fluctuation of Eq. 1 (ramp included) ``delay_s`` late (zero before it starts)."""
    sp = schedule.setpoint(t_s)
    if delay_s <= 0.0:
        return sp
    gross = dataclasses.replace(schedule, eps_rad=0.0)
    now, late, late_gross = gross.setpoint(t_s), schedule.setpoint(t_s - delay_s), gross.setpoint(t_s - delay_s)
    return sp._replace(
        angle_rad=now.angle_rad + late.angle_rad - late_gross.angle_rad,
        velocity_rad_per_s=now.velocity_rad_per_s + late.velocity_rad_per_s - late_gross.velocity_rad_per_s,
        acceleration_rad_per_s2=(now.acceleration_rad_per_s2 + late.acceleration_rad_per_s2
                                 - late_gross.acceleration_rad_per_s2))


def closed_loop_response(
    config: RigConfig,
    frequency_hz: float,
    *,
    in_contact: bool = True,
    feedforward_inertia_kgm2: float | None = None,
    feedforward_damping_nms_per_rad: float | None = None,
) -> complex:
    """Linear closed-loop transfer theta1 / theta_cmd of the servo + true drive at a frequency.

    ``G(s) = (J_ff s^2 + (c_ff + Kd) s + Kp) / (J_load s^2 + (c_load + Kd F(s)) s + Kp)`` with
    the true drive inertia (servo-bandwidth effect included), the driven gear carried in
    mesh (``J_load = J1 + I``, ``c_load = c``) if ``in_contact``, the velocity filter
    ``F(s) = 1 / (1 + s / 2 pi f_v)``, half-sample delays ``e^{-s dt/2}`` for the torque
    hold and for the backward difference of the encoder angle, and the command's delay
    ``e^{-s servo_delay_s}``.  Saturation and quantisation are ignored.
    """
    from .servo import nominal_feedforward

    tp = truth_parameters(config)
    d = config.drive
    jff0, cff0 = nominal_feedforward(config)
    jff = jff0 if feedforward_inertia_kgm2 is None else feedforward_inertia_kgm2
    cff = cff0 if feedforward_damping_nms_per_rad is None else feedforward_damping_nms_per_rad
    s = 2j * math.pi * frequency_hz
    j_load = tp.drive_inertia_kgm2 + (tp.driven_inertia_kgm2 if in_contact else 0.0)
    c_load = tp.damping_nms_per_rad if in_contact else 0.0
    dt = 1.0 / d.control_rate_hz
    hold = np.exp(-s * dt / 2.0)
    filt = 1.0 / (1.0 + s / (2 * math.pi * d.velocity_filter_hz))
    diff = hold  # the backward difference (1 - z^-1)/dt ~ s e^{-s dt/2}
    num = hold * (jff * s * s + cff * s + d.servo_kd_nms_per_rad * s + d.servo_kp_nm_per_rad)
    den = j_load * s * s + c_load * s + hold * (d.servo_kd_nms_per_rad * filt * diff * s + d.servo_kp_nm_per_rad)
    return complex(num / den * np.exp(-s * config.effects.servo_delay_s))
