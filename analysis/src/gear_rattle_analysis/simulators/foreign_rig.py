# ruff: noqa: E702  (the numba RK4 kernel keeps each stage's four assignments on one line)
"""An independent ("foreign") simulator of the gear-rattle rig, written from the seed paper.

Ottewill, Neild, Wilson, J. Sound Vib. 321 (2009) 913-935, Sections 2-4.  Nothing here is
imported from ``gear_rattle_analysis`` (its rig_sim / solver / synth / predict / runset writer):
the point is to produce run-sets whose physics and file format were written without the
project's code, so that a benchmark can tell whether the analysis is tuned to its own simulator.
``gear_rattle_analysis.geometry`` may be imported by :func:`crosscheck_geometry` only, to compare.

Model (SI, radians, both shaft angles positive in the direction of gross rotation)
---------------------------------------------------------------------------------
Drive gear: a displacement source.  Command (Eq. 1 plus the run-set ramp)::

    theta1_cmd(t) = 2 pi Omega t + u(t),   u(t) = eps(t) cos(2 pi Omega t + phi)

Ideal drive: theta1 = theta1_cmd.  Drive distortion (``drive_harmonic2_fraction`` h, a nonlinear
drive): the fluctuation carries a second harmonic, ``u(t) = eps(t) [cos(2 pi Omega t + phi) + h cos(2 (2 pi
Omega t + phi) + phi_2)]``; a pure lag (``drive_delay_s`` T): the fluctuation is ``u(t - T)``.  A
backlash other than the run-set's (``backlash_rad``).  ``servo_tracking`` effect: the achieved fluctuation p(t) is
u(t) through a 2nd-order low-pass, ``p'' = wb^2 (u - p) - 2 zeta wb p'`` (wb = 2 pi f_b,
zeta = 0.7); the gross rotation is unchanged.  (The project's own sim instead models a PD servo
on a motor inertia with feed-forward; this is a different, purely kinematic, tracking error.)

Geometry of the eccentric pair (Eqs. 2-3, 7): half centre distance R = centre_distance / 2,
base radius r_b = (z m / 2) cos(xi), R_bar = R + A sin(theta1g + d) with
``A = 0.5 sqrt(E1^2 + E2^2 - 2 E1 E2 cos Psi)`` and ``d = atan2(E2 cos Psi - E1, -E2 sin Psi)``
(derived here from the gear-centre positions with theta2g ~ theta1g + Psi: the X separation of the
gear centres is 2R + E2 cos(theta1g + Psi) - E1 cos(theta1g)).  Two static-transmission-error
(STE) models of the boundary:

* ``ste_model="paper"`` (default): Eq. 7 divided by r_b, ``s_ecc = (U / r_b) sin(theta1g + d)``,
  ``U / r_b = A / (R tan alpha_w)`` with alpha_w = arccos(r_b / R); the form the paper validates
  against its Fig. 7.
* ``ste_model="involute"``: my own first-order involute kinematics: moving a gear centre by a
  vector v moves its flank along the line of action by v.n, so the flank boundary (as a relative
  shaft angle) shifts by ``2 A tan(alpha_w) / R sin(theta1g + d)`` from the centre-distance change
  (half the change of the full backlash, 4 tan(alpha_w) dR / R, i.e. Eq. 6 per flank) plus the
  runout terms of Eqs. 23-24 (``E1/R sin theta1g + E2/R sin theta2g``, the component of the
  eccentricity perpendicular to the centre line).  Its amplitude differs from Eq. 7 (a factor
  2 tan^2(alpha_w) ~ 0.42 for the centre-distance part at the seed's alpha_w = 24.5 deg): the paper's
  Eq. 7 adds "the change in length of the line of action", which is not a relative rotation.
  Used for the variant rig only, to test that the analysis fits the sinusoid from the data.
  Here the centre-distance part widens and narrows the backlash band (each flank recedes),
  the runout part shifts it; in the ``paper`` model the whole band shifts by Eq. 7 (Eqs. 29-30).

Driven gear (Eq. 25, with the mesh written as a torque on the relative shaft angle)::

    J2 theta2'' = T_mesh - c theta2' - F_c tanh(theta2' / w_s) + m g E2 cos(theta2g)

Contact (Eqs. 28-29 with a damped compliant flank, allowed by Sec. 3.4 / Eq. 44):
q = theta1 - theta2, positive-drive gap g+ = q - s_pos(theta1g) - beta, back flank
g- = s_neg(theta1g) - q - beta; where g > 0 the flank pushes with ``max(0, k g + c_c g')``
(no adhesion: the force never pulls).  k = 1.0e4 N m/rad (torsional, relative shaft angle):
the steel mesh alone is ~ c_gamma b r_b^2 = 20 N/(mm um) x 7.5 mm x (50.7 mm)^2 = 3.9e5 N m/rad;
in series with the torsion of ~20 mm steel shafts (~1.3e4 N m/rad each side) this lumped k
(the paper's "lumped torsional rigidity of the shaft assemblies") gives a 312 Hz contact mode
with the seed inertia (the project uses 259 N m/rad, a 50 Hz mode).  c_c from a contact damping
ratio zeta_c = 0.10 (restitution ~ 0.73, dry steel).

Tooth errors (effect ``tooth_errors``): static transmission error beyond the once-per-rev
sinusoid, on each flank independently, a function of the drive's geometric angle (1:1 pair:
the same tooth pairs meet every revolution):
* pitch errors: one random value per tooth pair, a staircase over the z mesh intervals with
  raised-cosine hand-overs over 30 % of a pitch (the load passes from one pair to the next);
* profile errors: harmonics 1..3 of the mesh frequency (z, 2z, 3z per rev), amplitudes 1, 1/2,
  1/4, random phases;
the mean and the 1/rev Fourier component are removed (they are indistinguishable from
eccentricity), 60 % of the variance is pitch, 40 % profile, total RMS scaled to the drawn value.
(The project's sim uses Fourier harmonics 2..z-1/rev for pitch and sidebands of the mesh
harmonics; this is a time-domain staircase with its sharp hand-overs.)

Encoders: floor((theta + offset) / q) q with q = 2 pi / counts_per_rev, a random zero offset per
shaft per run.  Integration: classical RK4 at a fixed step h = 1 / (fs n_sub), the command and
the tooth-error tables evaluated at the stage times; default n_sub = 20 (50 us, omega_c h = 0.1).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numba
import numpy as np

__all__ = ["Rig", "Physics", "Hidden", "RunSpec", "ForeignRig", "base_radius", "eccentricity_terms",
           "ste_ecc_table", "tooth_error_table", "write_runset", "write_ripple_runset", "critical_eps", "crosscheck_geometry",
           "disconnection_amplitudes"]

TWO_PI = 2.0 * math.pi
GRAVITY = 9.81


# ----------------------------------------------------------------------------- parameters
@dataclass
class Rig:
    teeth: int = 18
    module_m: float = 0.006
    pressure_angle_rad: float = 0.3490658504
    centre_distance_m: float = 0.1115
    backlash_rad: float = 0.03
    eccentricity_drive_m: float = 4.826e-5
    eccentricity_driven_m: float = 5.588e-5
    alignment_rad: float = 3.14159
    damping_nms_per_rad: float = 0.007
    driven_inertia_kgm2: float = 2.593e-3
    driven_mass_kg: float = 0.54
    encoder_counts_per_rev: int = 40000
    sample_rate_hz: float = 1000.0

    def runset_dict(self) -> dict:
        return asdict(self)


@dataclass
class Physics:
    """What the run-set does not state (the foreign rig's own choices)."""
    contact_stiffness_nm_per_rad: float = 1.0e4
    contact_damping_ratio: float = 0.10
    ste_model: str = "paper"               # "paper" (Eq. 7) or "involute"
    friction_velocity_scale: float = 0.05  # rad/s, tanh regularisation of Coulomb friction
    random_start_angle: bool = False       # geometric drive angle at t = 0 random (else 0)
    substeps: int = 20


@dataclass
class Hidden:
    """The hidden truth of one scenario (kept by the benchmark, never written to the run-set).

    Each effect acts when its value is set (several at once make a compound scenario); ``effect``
    names the scenario only.
    """
    effect: str = "none"
    tooth_error_rms_rad: float = 0.0
    servo_bandwidth_hz: float = 0.0         # 0: ideal drive
    servo_damping_ratio: float = 0.7
    friction_torque_nm: float = 0.0
    damping_factor: float = 1.0             # actual c / nominal c
    tooth_seed: int = 0
    drive_harmonic2_fraction: float = 0.0   # second harmonic of the drive fluctuation, share of eps
    drive_harmonic2_phase_rad: float = 0.0
    drive_delay_s: float = 0.0              # the fluctuation this late
    backlash_rad: float = 0.0               # true full backlash (0: the run-set's)
    driven_torque_ripple_nm: float = 0.0    # R of R sin(n theta2) on the driven shaft (any effect name)
    driven_torque_ripple_order: int = 3     # n, per revolution of the driven shaft


@dataclass
class RunSpec:
    id: str
    epsilon_rad: float
    phase_rad: float
    rotation_hz: float
    baseline_s: float
    ramp_s: float
    forcing_s: float


# ----------------------------------------------------------------------------- geometry
def base_radius(rig: Rig) -> float:
    return 0.5 * rig.teeth * rig.module_m * math.cos(rig.pressure_angle_rad)


def eccentricity_terms(rig: Rig) -> dict:
    """A, d (Eq. 3, derived), alpha_w, and the STE amplitudes of both models."""
    e1, e2, psi = rig.eccentricity_drive_m, rig.eccentricity_driven_m, rig.alignment_rad
    # gear-centre X separation 2R + E2 cos(th + psi) - E1 cos(th) = 2R + 2 A sin(th + d)
    sin_coef = -e2 * math.sin(psi) / 2.0      # coefficient of sin(th): A cos d
    cos_coef = (e2 * math.cos(psi) - e1) / 2.0  # coefficient of cos(th): A sin d
    a = math.hypot(sin_coef, cos_coef)
    d = math.atan2(cos_coef, sin_coef)
    r = 0.5 * rig.centre_distance_m
    rb = base_radius(rig)
    alpha_w = math.acos(rb / r)
    u_over_rb = a / (r * math.tan(alpha_w))  # Eq. 7 / r_b: (r_b/R^2) A R / sqrt(R^2 - r_b^2)
    invol = 2.0 * a * math.tan(alpha_w) / r   # per-flank shift of the centre-distance change
    return {"A_m": a, "d_rad": d, "R_m": r, "rb_m": rb, "alpha_w_rad": alpha_w,
            "paper_ste_rad": u_over_rb, "involute_cd_ste_rad": invol}


def ste_ecc_table(rig: Rig, phys: Physics, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eccentricity STE of both flank boundaries (relative shaft angle) and d/dtheta1g over one rev.

    Returns ``(s_pos, ds_pos, s_neg, ds_neg)``: positive-drive flank at ``q = beta + s_pos``,
    back flank at ``q = -beta + s_neg``.  ``paper``: the band shifts by Eq. 7 (x of Eq. 30 with
    B(x, beta) of Eq. 29: both boundaries move together).  ``involute``: the centre-distance part
    widens/narrows the band symmetrically (each flank recedes by 2 A tan(alpha_w)/R sin), the
    runout part (Eqs. 23-24) shifts it.
    """
    th = TWO_PI * np.arange(n) / n
    g = eccentricity_terms(rig)
    if phys.ste_model == "paper":
        amp = g["paper_ste_rad"]
        s = amp * np.sin(th + g["d_rad"])
        ds = amp * np.cos(th + g["d_rad"])
        return s, ds, s, ds
    if phys.ste_model == "involute":
        r = g["R_m"]
        e1, e2, psi = rig.eccentricity_drive_m, rig.eccentricity_driven_m, rig.alignment_rad
        cd = g["involute_cd_ste_rad"] * np.sin(th + g["d_rad"])
        dcd = g["involute_cd_ste_rad"] * np.cos(th + g["d_rad"])
        ro = (e1 / r) * np.sin(th) + (e2 / r) * np.sin(th + psi)
        dro = (e1 / r) * np.cos(th) + (e2 / r) * np.cos(th + psi)
        return cd + ro, dcd + dro, -cd + ro, -dcd + dro
    raise ValueError(f"ste_model {phys.ste_model!r}")


def tooth_error_table(teeth: int, rms: float, rng: np.random.Generator, n: int,
                      pitch_share: float = 0.6, handover: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """One flank's tooth-error STE over one revolution (value, d/dtheta), see module notes."""
    th = TWO_PI * np.arange(n) / n
    if rms <= 0.0:
        return np.zeros(n), np.zeros(n)
    # pitch staircase with raised-cosine hand-overs
    p = rng.standard_normal(teeth)
    pos = th * teeth / TWO_PI                  # in pitches
    k = np.floor(pos).astype(int)
    f = pos - k
    stair = p[k % teeth].copy()
    w = handover
    hi = f > 1.0 - w / 2
    lo = f < w / 2
    xh = (f[hi] - (1.0 - w / 2)) / w           # 0..0.5
    stair[hi] = p[k[hi] % teeth] + (p[(k[hi] + 1) % teeth] - p[k[hi] % teeth]) * 0.5 * (1 - np.cos(np.pi * xh))
    xl = (f[lo] + w / 2) / w                   # 0.5..1
    stair[lo] = p[(k[lo] - 1) % teeth] + (p[k[lo] % teeth] - p[(k[lo] - 1) % teeth]) * 0.5 * (1 - np.cos(np.pi * xl))
    # profile: harmonics of the mesh frequency
    prof = np.zeros(n)
    for h, a in ((1, 1.0), (2, 0.5), (3, 0.25)):
        prof += a * np.sin(h * teeth * th + rng.uniform(0, TWO_PI))

    def clean(y):
        y = y - y.mean()
        c1 = 2 * np.mean(y * np.cos(th))
        s1 = 2 * np.mean(y * np.sin(th))
        return y - c1 * np.cos(th) - s1 * np.sin(th)

    stair = clean(stair)
    prof = clean(prof)
    stair *= math.sqrt(pitch_share) / np.sqrt(np.mean(stair ** 2))
    prof *= math.sqrt(1 - pitch_share) / np.sqrt(np.mean(prof ** 2))
    y = clean(stair + prof)
    y *= rms / np.sqrt(np.mean(y ** 2))
    # derivative by spectral differentiation (periodic, exact for the table)
    yk = np.fft.rfft(y)
    kk = np.arange(len(yk))
    dy = np.fft.irfft(1j * kk * yk, n)
    return y, dy


# ----------------------------------------------------------------------------- the kernel
@numba.njit(cache=True)
def _interp(tab, th, n):
    x = (th % TWO_PI) * (n / TWO_PI)
    i = int(x)
    if i >= n:
        i = n - 1
    fr = x - i
    j = i + 1
    if j >= n:
        j = 0
    return tab[i] + fr * (tab[j] - tab[i])


@numba.njit(cache=True)
def _cmd(t, omega_hz, eps, phase, t_base, t_ramp, h2=0.0, ph2=0.0):
    """Command fluctuation u(t) (Eq. 1 with the run-set ramp; h2: a second harmonic, share of eps)."""
    if t <= t_base:
        e = 0.0
    elif t < t_base + t_ramp:
        e = eps * (t - t_base) / t_ramp
    else:
        e = eps
    a = TWO_PI * omega_hz * t + phase
    return e * (math.cos(a) + h2 * math.cos(2.0 * a + ph2))


@numba.njit(cache=True)
def _cmd_dot(t, omega_hz, eps, phase, t_base, t_ramp, h2=0.0, ph2=0.0):
    w = TWO_PI * omega_hz
    if t <= t_base:
        return 0.0
    elif t < t_base + t_ramp:
        e = eps * (t - t_base) / t_ramp
        de = eps / t_ramp
    else:
        e = eps
        de = 0.0
    a = w * t + phase
    return (de * (math.cos(a) + h2 * math.cos(2.0 * a + ph2))
            - e * w * (math.sin(a) + 2.0 * h2 * math.sin(2.0 * a + ph2)))


@numba.njit(cache=True)
def _rhs(t, y, par, spos, dspos, sneg, dsneg, n):
    # y: p, pd (achieved fluctuation), th2, w2 ;  par: see simulate()
    omega_hz = par[0]; eps = par[1]; phase = par[2]; tb = par[3]; tr = par[4]
    ideal = par[5]; wb = par[6]; zb = par[7]
    beta = par[8]; k = par[9]; cc = par[10]; c = par[11]; fc = par[12]; ws = par[13]
    j2 = par[14]; mge = par[15]; th0 = par[16]; th2g0 = par[17]
    h2 = par[18]; ph2 = par[19]; tl = t - par[20]
    w = TWO_PI * omega_hz
    if ideal > 0.5:
        p = _cmd(tl, omega_hz, eps, phase, tb, tr, h2, ph2)
        pd = _cmd_dot(tl, omega_hz, eps, phase, tb, tr, h2, ph2)
        dp = 0.0
        dpd = 0.0
    else:
        p = y[0]
        pd = y[1]
        u = _cmd(tl, omega_hz, eps, phase, tb, tr, h2, ph2)
        dp = pd
        dpd = wb * wb * (u - p) - 2.0 * zb * wb * pd
    th1 = w * t + p
    w1 = w + pd
    th2 = y[2]
    w2 = y[3]
    th1g = th1 + th0
    q = th1 - th2
    qd = w1 - w2
    torque = 0.0
    sp = _interp(spos, th1g, n)
    gp = q - sp - beta
    if gp > 0.0:
        gpd = qd - _interp(dspos, th1g, n) * w1
        f = k * gp + cc * gpd
        if f > 0.0:
            torque += f
    sn = _interp(sneg, th1g, n)
    gn = sn - q - beta
    if gn > 0.0:
        gnd = _interp(dsneg, th1g, n) * w1 - qd
        f = k * gn + cc * gnd
        if f > 0.0:
            torque -= f
    ripple = par[21] * math.sin(par[22] * (th2 - th2g0)) if par[21] != 0.0 else 0.0
    acc = (torque - c * w2 - fc * math.tanh(w2 / ws) + mge * math.cos(th2 - th2g0) + ripple) / j2
    return dp, dpd, w2, acc, th1


@numba.njit(cache=True)
def _simulate(par, y0, dt, nsub, nsamp, spos, dspos, sneg, dsneg, n, out1, out2):
    h = dt / nsub
    y = y0.copy()
    k1 = np.empty(4); k2 = np.empty(4); k3 = np.empty(4); k4 = np.empty(4); yt = np.empty(4)
    t = 0.0
    for i in range(nsamp):
        a, b, cc_, d, th1 = _rhs(t, y, par, spos, dspos, sneg, dsneg, n)
        out1[i] = th1
        out2[i] = y[2]
        for s in range(nsub):
            tt = t + s * h
            a, b, cc_, d, th1 = _rhs(tt, y, par, spos, dspos, sneg, dsneg, n)
            k1[0] = a; k1[1] = b; k1[2] = cc_; k1[3] = d
            for m in range(4):
                yt[m] = y[m] + 0.5 * h * k1[m]
            a, b, cc_, d, th1 = _rhs(tt + 0.5 * h, yt, par, spos, dspos, sneg, dsneg, n)
            k2[0] = a; k2[1] = b; k2[2] = cc_; k2[3] = d
            for m in range(4):
                yt[m] = y[m] + 0.5 * h * k2[m]
            a, b, cc_, d, th1 = _rhs(tt + 0.5 * h, yt, par, spos, dspos, sneg, dsneg, n)
            k3[0] = a; k3[1] = b; k3[2] = cc_; k3[3] = d
            for m in range(4):
                yt[m] = y[m] + h * k3[m]
            a, b, cc_, d, th1 = _rhs(tt + h, yt, par, spos, dspos, sneg, dsneg, n)
            k4[0] = a; k4[1] = b; k4[2] = cc_; k4[3] = d
            for m in range(4):
                y[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
        t = (i + 1) * dt
    return y


# ----------------------------------------------------------------------------- one rig
TABLE_POINTS_PER_TOOTH = 512


class ForeignRig:
    def __init__(self, rig: Rig, hidden: Hidden, phys: Physics | None = None) -> None:
        self.rig = rig
        self.hidden = hidden
        self.phys = phys or Physics()
        self.n = rig.teeth * TABLE_POINTS_PER_TOOTH
        s, ds, s_n, ds_n = ste_ecc_table(rig, self.phys, self.n)
        if hidden.tooth_error_rms_rad > 0:
            trng = np.random.default_rng(hidden.tooth_seed)
            tp, dtp = tooth_error_table(rig.teeth, hidden.tooth_error_rms_rad, trng, self.n)
            tn, dtn = tooth_error_table(rig.teeth, hidden.tooth_error_rms_rad, trng, self.n)
        else:
            tp = dtp = tn = dtn = np.zeros(self.n)
        self.tooth_pos = tp
        self.spos, self.dspos = s + tp, ds + dtp
        self.sneg, self.dsneg = s_n + tn, ds_n + dtn

    @property
    def contact_damping(self) -> float:
        return 2.0 * self.phys.contact_damping_ratio * math.sqrt(
            self.phys.contact_stiffness_nm_per_rad * self.rig.driven_inertia_kgm2)

    def simulate_true(self, run: RunSpec, start_angle_rad: float = 0.0, substeps: int | None = None):
        """True (unquantised) drive and driven angles at the sample times, driven zero = start."""
        rig, hid, ph = self.rig, self.hidden, self.phys
        nsub = substeps or ph.substeps
        fs = rig.sample_rate_hz
        dur = run.baseline_s + run.ramp_s + run.forcing_s
        nsamp = int(round(dur * fs))
        beta = 0.5 * (hid.backlash_rad if hid.backlash_rad > 0 else rig.backlash_rad)
        k = ph.contact_stiffness_nm_per_rad
        c = rig.damping_nms_per_rad * hid.damping_factor
        w = TWO_PI * run.rotation_hz
        ideal = 0.0 if hid.servo_bandwidth_hz > 0 else 1.0
        wb = TWO_PI * max(hid.servo_bandwidth_hz, 1e-9)
        fc = hid.friction_torque_nm
        mge = rig.driven_mass_kg * GRAVITY * rig.eccentricity_driven_m
        th0 = start_angle_rad
        # steady rotation in contact on the drive flank: q = beta + s_pos + static deflection
        drag = c * w + fc * math.tanh(w / ph.friction_velocity_scale)
        sp0 = float(np.interp(th0 % TWO_PI, TWO_PI * np.arange(self.n) / self.n, self.spos))
        dsp0 = float(np.interp(th0 % TWO_PI, TWO_PI * np.arange(self.n) / self.n, self.dspos))
        th2_0 = -(beta + sp0 + drag / k)
        w2_0 = w * (1.0 - dsp0)
        # gravity: m g E2 cos(theta2g), theta2g = theta1g + Psi at the start (Eq. 25 with Eq. 26)
        th2g0 = th2_0 - (th0 + rig.alignment_rad)
        par = np.array([run.rotation_hz, run.epsilon_rad, run.phase_rad, run.baseline_s, run.ramp_s,
                        ideal, wb, hid.servo_damping_ratio, beta, k, self.contact_damping, c, fc,
                        ph.friction_velocity_scale, rig.driven_inertia_kgm2, mge, th0, th2g0,
                        hid.drive_harmonic2_fraction, hid.drive_harmonic2_phase_rad, hid.drive_delay_s,
                        hid.driven_torque_ripple_nm, float(hid.driven_torque_ripple_order)])
        y0 = np.array([0.0, 0.0, th2_0, w2_0])
        out1 = np.empty(nsamp)
        out2 = np.empty(nsamp)
        _simulate(par, y0, 1.0 / fs, nsub, nsamp, self.spos, self.dspos, self.sneg, self.dsneg,
                  self.n, out1, out2)
        t = np.arange(nsamp) / fs
        return t, out1, out2

    def encoder(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        q = TWO_PI / self.rig.encoder_counts_per_rev
        off = rng.uniform(0.0, TWO_PI) + q * rng.integers(-10 ** 6, 10 ** 6)
        return np.floor((theta + off) / q) * q


# ----------------------------------------------------------------------------- writer
def write_runset(path: Path, rig: Rig, runs: list[RunSpec], arrays: list[tuple], description: str) -> None:
    """runset.json + one CSV per run, written from the format spec (not the project's writer)."""
    path.mkdir(parents=True, exist_ok=True)
    index = {"format": "gear-rattle-runset/1", "description": description,
             "rig": rig.runset_dict(), "runs": []}
    for run, (t, a1, a2) in zip(runs, arrays):
        fname = f"{run.id}.csv"
        index["runs"].append({"id": run.id, "file": fname, "epsilon_rad": round(run.epsilon_rad, 6),
                              "phase_rad": round(run.phase_rad, 6), "rotation_hz": run.rotation_hz,
                              "baseline_s": run.baseline_s, "ramp_s": run.ramp_s, "forcing_s": run.forcing_s})
        with open(path / fname, "w") as fh:
            fh.write("time_s,drive_angle_rad,driven_angle_rad\n")
            lines = [f"{ti:.4f},{x1:.9f},{x2:.9f}" for ti, x1, x2 in zip(t.tolist(), a1.tolist(), a2.tolist())]
            fh.write("\n".join(lines))
            fh.write("\n")
    with open(path / "runset.json", "w") as fh:
        json.dump(index, fh, indent=1)


def write_ripple_runset(path: Path, ripple_nm: float, order: int, seed: int) -> Path:
    """The seed rig (ideal drive, stiff contact) with a driven-shaft ripple ``ripple_nm sin(order theta2)``
    hidden: 12 runs (0.8, 0.95, 1.05 x eps_c at four phases from 0.3654 rad), 4 s baseline, 1 s ramp, 10 s
    forcing, encoder noise from ``seed``; written to ``path`` (returned)."""
    rig = Rig()
    sim = ForeignRig(rig, Hidden(effect="driven_torque_ripple", driven_torque_ripple_nm=ripple_nm,
                                 driven_torque_ripple_order=order), Physics())
    eps_c = critical_eps(rig, 1.0)
    runs, arrays = [], []
    for i, (fe, kp) in enumerate((fe, kp) for fe in (0.8, 0.95, 1.05) for kp in range(4)):
        run = RunSpec(f"r{i:02d}", round(fe * eps_c, 4), round((0.3654 + kp * math.pi / 2) % (2 * math.pi), 4),
                      1.0, 4.0, 1.0, 10.0)
        rng = np.random.default_rng([seed, i])
        t, th1, th2 = sim.simulate_true(run)
        arrays.append((t, sim.encoder(th1, rng), sim.encoder(th2, rng)))
        runs.append(run)
    write_runset(path, rig, runs, arrays, description="independent simulator, hidden effect")
    return path


def critical_eps(rig: Rig, rotation_hz: float, damping_factor: float = 1.0) -> float:
    """Linear theory (Eqs. 42, 47-48, stiff contact, no eccentricity): H = 2 pi delta at
    eps_c = delta / sqrt(4 pi^2 + delta^2), delta = c / (J2 Omega)."""
    delta = rig.damping_nms_per_rad * damping_factor / (rig.driven_inertia_kgm2 * rotation_hz)
    return delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)


def crosscheck_geometry(rig: Rig) -> dict:
    """Compare my A, d, U/r_b with gear_rattle_analysis.geometry (import only here)."""
    mine = eccentricity_terms(rig)
    out = {"mine": mine}
    try:
        from gear_rattle_analysis import geometry, params
        gr = params.gear_rig_from_mapping(rig.runset_dict())
        g = geometry.eccentricity_geometry(gr)
        out["project"] = {"A_m": g.centre_distance_amplitude_m, "d_rad": g.centre_distance_phase_rad,
                          "ste_rad": g.ste_amplitude_rad, "rb_m": g.base_radius_m, "R_m": g.half_centre_distance_m}
    except Exception as exc:  # pragma: no cover - report only
        out["project_error"] = repr(exc)
    return out


def disconnection_amplitudes(t, th1, th2, rig: Rig, s_pos_fn, run: RunSpec) -> np.ndarray:
    """Per forcing period max departure from the positive flank (for self-checks)."""
    x = th1 - th2 - s_pos_fn(th1)
    x = x - np.median(x[t < run.baseline_s])
    t0 = run.baseline_s + run.ramp_s
    per = 1.0 / run.rotation_hz
    amps = []
    k = 0
    while t0 + (k + 1) * per <= t[-1]:
        m = (t >= t0 + k * per) & (t < t0 + (k + 1) * per)
        amps.append(-x[m].min())
        k += 1
    return np.array(amps)
