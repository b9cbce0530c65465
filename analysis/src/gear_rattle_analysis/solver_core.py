"""Numba kernels of the exact event-driven solver of Eq. 43 / Eqs. 49-50 (see ``solver.py``).

Everything here is non-dimensional (time tau = Omega t, displacement x in rad).  The public,
documented API lives in :mod:`gear_rattle_analysis.solver`; this module holds the compiled
kernels only.  The packed arrays are built by ``solver._pack`` (closed-form coefficients of
every region, see below and ``docs/solver.md``).  Every kernel was checked against scipy
``solve_ivp`` through ``solver.simulate`` (``tests/analysis/test_solver.py``).

Regions (codes)
---------------
FREE (0)   free flight, x'' + delta x' = f                                   (Eq. 49)
POS (1)    stiff positive contact, x > b_pos                                 (Eq. 43 with B of Eq. 29)
NEG (2)    stiff negative contact, x < b_neg
SPOS (3)   impact law, stuck on the positive flank, x = b_pos (Eq. 61 generalised)
SNEG (4)   impact law, stuck on the negative flank, x = b_neg

Coefficient rows of ``coef`` (complex, K harmonics; a row Y means sum_k Re(Y_k exp(i 2 pi k tau)))
--------------------------------------------------------------------------------------------------
0 particular solution of free flight (secular term mean/delta * tau held separately)
1 particular solution of positive contact, 2 of negative contact
3 g_pos (x in SPOS), 4 g_neg (x in SNEG), 5 g_pos (b_pos), 6 g_neg (b_neg)
7 Q_pos: R_pos = f - b_pos'' - delta b_pos' (contact force needed to stay stuck)
8 Q_neg: the same on the negative flank
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray, njit, prange, types
from numba.extending import intrinsic

FREE = 0
POS = 1
NEG = 2
SPOS = 3
SNEG = 4

# event kinds recorded in the event log
EV_ENTER_POS = 1
EV_LEAVE_POS = 2
EV_ENTER_NEG = 3
EV_LEAVE_NEG = 4
EV_IMPACT_POS = 5
EV_STICK_POS = 6
EV_LOSS_POS = 7
EV_IMPACT_NEG = 8
EV_STICK_NEG = 9
EV_LOSS_NEG = 10

# indices into the float model-parameter vector mp
MP_DELTA = 0
MP_BETA = 1
MP_KAPPA = 2
MP_DAMP = 3  # delta + delta_c (total damping in contact)
MP_HOMTYPE = 4  # 0 under-, 1 over-, 2 critically damped contact
MP_A = 5  # D/2
MP_OM = 6  # damped contact frequency (underdamped)
MP_R1 = 7  # real roots (overdamped) / double root (critical) in R1
MP_R2 = 8
MP_MEAN = 9  # forcing mean
MP_P1 = 10  # free-flight secular slope mean/delta
MP_CPOS = 11  # constant of the positive contact particular solution beta + mean/kappa
MP_CNEG = 12
MP_E = 13  # restitution
MP_VSTICK = 14  # stick threshold of the relative velocity
MP_MODE = 15  # 0 stiff, 1 impact
MP_PERT = 16  # 1 if loss perturbation active
MP_S = 17
MP_V = 18
MP_TOLH = 19  # grazing tolerance of the displacement event functions
MP_TOLR = 20  # grazing tolerance of the force event functions
MP_DTFREE = 21
MP_DTCON = 22
MP_HASGP = 23
MP_HASGN = 24
MP_SUMW1 = 25  # sum_k w_k |X_pos,k|: bound on the particular part of x' in positive contact
MP_TOLV = 26  # noise tolerance of event-function derivatives at a segment start
MP_QS = 27  # static contact deflection mean/kappa (q = mean/kappa + P(tau), see _pos_safe_step)
MP_M6P = 28  # sum_k w_k^6 (|X_free,k| + |G_pos,k|): bound on the particular part of g_0^(6) in free flight
MP_M6N = 29  # the same with G_neg (g_1)
MP_M4F = 30  # sum_k w_k^4 |X_k| of free flight (row 0): bound on P^(4) (Taylor state of _root)
MP_M4P = 31  # the same for positive contact (row 1)
MP_M4N = 32  # the same for negative contact (row 2)
MP_SQK = 33  # sqrt(kappa)
MP_N = 34

TWO_PI = 2.0 * math.pi


@intrinsic
def _data_ptr(typingctx, arr):
    """Data pointer of a C-contiguous array (numba intrinsic), for :func:`_unmanaged`."""
    sig = types.CPointer(arr.dtype)(arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return ary.data

    return sig, codegen


@njit(cache=True, fastmath=False, error_model="numpy")
def _unmanaged(a):
    """A view of the C-contiguous array ``a`` without a reference-counted owner (numba ``carray``).

    Every call of a compiled helper increments and decrements the reference count of each array
    argument with atomic instructions (~6 per closed-form evaluation, half the run time measured
    with ``perf``; in ``batch_kernel`` the per-point slices share one owner, so the two threads
    also contend for its cache line).  Views without an owner skip these.  The caller keeps
    ``a`` alive for as long as the view is used.
    """
    return carray(_data_ptr(a), a.shape)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _mx(a, b):
    """max(a, b) with Python's semantics (a unless b > a), inlined (the builtin is a star-args call)."""
    return b if b > a else a


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _mn(a, b):
    """min(a, b) with Python's semantics (a unless b < a), inlined."""
    return b if b < a else a


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _sign_var5(b0, b1, b2, b3, b4):
    """Number of sign changes in the sequence b0..b4 (zeros skipped)."""
    n = 0
    last = 0.0
    for b in (b0, b1, b2, b3, b4):
        if b != 0.0:
            if last != 0.0 and (b > 0.0) != (last > 0.0):
                n += 1
            last = b
    return n


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _fsum(coef, row, t):
    """Return sum_k Re(Y_k e^{i w_k t}) and its first three tau derivatives, w_k = 2 pi k."""
    tr = t - math.floor(t)
    th = TWO_PI * tr
    c1 = math.cos(th)
    s1 = math.sin(th)
    zr = 1.0
    zi = 0.0
    v = 0.0
    d1 = 0.0
    d2 = 0.0
    d3 = 0.0
    K = coef.shape[1]
    for k in range(K):
        zr, zi = zr * c1 - zi * s1, zr * s1 + zi * c1
        y = coef[row, k]
        yr = y.real
        yi = y.imag
        if yr == 0.0 and yi == 0.0:
            continue
        w = TWO_PI * (k + 1)
        re = yr * zr - yi * zi
        im = yr * zi + yi * zr
        v += re
        d1 -= w * im
        d2 -= w * w * re
        d3 += w * w * w * im
    return v, d1, d2, d3


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _hom(s, A, B, mp):
    """Homogeneous contact solution, three derivatives and the decay factor e^{-D s/2} at local time s.

    Roots of s^2 + D s + kappa; the decay factor is returned for the underdamped case only (1 else).
    """
    ht = mp[MP_HOMTYPE]
    if ht == 0.0:
        a = mp[MP_A]
        om = mp[MP_OM]
        e = math.exp(-a * s)
        c = math.cos(om * s)
        sn = math.sin(om * s)
        A1 = -a * A + om * B
        B1 = -a * B - om * A
        A2 = -a * A1 + om * B1
        B2 = -a * B1 - om * A1
        A3 = -a * A2 + om * B2
        B3 = -a * B2 - om * A2
        return e * (A * c + B * sn), e * (A1 * c + B1 * sn), e * (A2 * c + B2 * sn), e * (A3 * c + B3 * sn), e
    elif ht == 1.0:
        r1 = mp[MP_R1]
        r2 = mp[MP_R2]
        e1 = math.exp(r1 * s)
        e2 = math.exp(r2 * s)
        return (
            A * e1 + B * e2,
            r1 * A * e1 + r2 * B * e2,
            r1 * r1 * A * e1 + r2 * r2 * B * e2,
            r1 * r1 * r1 * A * e1 + r2 * r2 * r2 * B * e2,
            1.0,
        )
    else:
        r = mp[MP_R1]
        e = math.exp(r * s)
        return (
            (A + B * s) * e,
            (B + r * (A + B * s)) * e,
            (2.0 * r * B + r * r * (A + B * s)) * e,
            (3.0 * r * r * B + r * r * r * (A + B * s)) * e,
            1.0,
        )


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _init_seg(reg, t0, x0, v0, seg, coef, mp):
    """Fit the constants of the closed-form solution of region ``reg`` to x(t0) = x0, x'(t0) = v0.

    Segment layout: seg[0] t0, seg[1] x0, seg[2], seg[3] the constants (free flight: seg[3] = B,
    seg[4] = P(t0); contact: A, B of the homogeneous part), seg[5] v0, seg[6] sqrt(kappa) rho,
    seg[7] the evaluation counter, seg[8] rho = |A + i B|, seg[9] phi = atan2(A, B) (underdamped
    contact: A cos(w s) + B sin(w s) = rho sin(w s + phi)).  Returns the value and the second
    derivative of the region's Fourier sum at t0 (contact; zeros otherwise).
    """
    seg[0] = t0
    seg[1] = x0
    seg[5] = v0
    if reg == FREE:
        v, d1, _, _ = _fsum(coef, 0, t0)
        seg[4] = v
        # x = x0 + p1 s + (P(t) - P(t0)) + B expm1(-delta s)  ->  x'(t0) = p1 + P'(t0) - delta B
        seg[3] = (mp[MP_P1] + d1 - v0) / mp[MP_DELTA]
    elif reg == POS or reg == NEG:
        c = mp[MP_CPOS] if reg == POS else mp[MP_CNEG]
        v, d1, d2, _ = _fsum(coef, reg, t0)
        h0 = x0 - c - v
        hv0 = v0 - d1
        ht = mp[MP_HOMTYPE]
        if ht == 0.0:
            seg[2] = h0
            seg[3] = (hv0 + mp[MP_A] * h0) / mp[MP_OM]
            rho = math.sqrt(seg[2] * seg[2] + seg[3] * seg[3])
            seg[6] = rho * mp[MP_SQK]
            seg[8] = rho
            seg[9] = math.atan2(seg[2], seg[3])
        elif ht == 1.0:
            r1 = mp[MP_R1]
            r2 = mp[MP_R2]
            A = (hv0 - r2 * h0) / (r1 - r2)
            seg[2] = A
            seg[3] = h0 - A
        else:
            seg[2] = h0
            seg[3] = hv0 - mp[MP_R1] * h0
        return v, d2
    return 0.0, 0.0


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _gfun(reg, t, x, xd, xdd, coef, mp, out):
    """Store x, x', x'' (out[0:3]), the region's event functions g_j, g_j', g_j'' (out[3+3j:6+3j]) and t (out[9]).

    Event functions are negative inside the region; a crossing to positive is an event.
    Returns the number of event functions of the region.
    """
    beta = mp[MP_BETA]
    out[0] = x
    out[1] = xd
    out[2] = xdd
    out[9] = t
    if reg == FREE or reg == POS:
        if mp[MP_HASGP] != 0.0:
            gv, gd1, gd2, _ = _fsum(coef, 5, t)
        else:
            gv, gd1, gd2 = 0.0, 0.0, 0.0
        sg = 1.0 if reg == FREE else -1.0
        out[3] = sg * (x - beta - gv)
        out[4] = sg * (xd - gd1)
        out[5] = sg * (xdd - gd2)
        if reg == POS:
            return 1
    if reg == FREE or reg == NEG:
        if mp[MP_HASGN] != 0.0:
            gv, gd1, gd2, _ = _fsum(coef, 6, t)
        else:
            gv, gd1, gd2 = 0.0, 0.0, 0.0
        sg = 1.0 if reg == NEG else -1.0
        o = 6 if reg == FREE else 3
        out[o] = sg * (x + beta - gv)
        out[o + 1] = sg * (xd - gd1)
        out[o + 2] = sg * (xdd - gd2)
        return 2 if reg == FREE else 1
    # stuck: g = -R (SPOS) or +R (SNEG)
    row = 7 if reg == SPOS else 8
    rv, rd1, rd2, _ = _fsum(coef, row, t)
    sg = -1.0 if reg == SPOS else 1.0
    out[3] = sg * (mp[MP_MEAN] + rv)
    out[4] = sg * rd1
    out[5] = sg * rd2
    return 1


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _probe(reg, t, seg, coef, mp, out):
    """Evaluate the closed form of region ``reg`` at t: x, x', x'' and the event functions (see :func:`_gfun`).

    Also out[10] = x^(3) and out[11] = a bound M4 on |x^(4)| near t (free flight:
    sum_k w_k^4 |X_k| + delta^4 |B| e^{-delta s}; underdamped contact: sum_k w_k^4 |X_k| +
    kappa^2 rho e^{-a s}, since every derivative of the damped rotation multiplies its amplitude
    by |-a + i w| = sqrt(kappa); +inf where no Taylor state is used), for :func:`_root`.
    Returns the number of event functions of the region; counts one evaluation in seg[7].
    """
    s = t - seg[0]
    seg[7] += 1.0  # work counter (number of closed-form evaluations)
    if reg == FREE:
        delta = mp[MP_DELTA]
        v, d1, d2, d3 = _fsum(coef, 0, t)
        B = seg[3]
        em1 = math.expm1(-delta * s)
        e = 1.0 + em1
        x = seg[1] + mp[MP_P1] * s + (v - seg[4]) + B * em1
        xd = mp[MP_P1] + d1 - delta * B * e
        xdd = d2 + delta * delta * B * e
        n = _gfun(reg, t, x, xd, xdd, coef, mp, out)
        d2e = delta * delta * e
        out[10] = d3 - delta * d2e * B
        out[11] = mp[MP_M4F] + d2e * delta * delta * abs(B)
        return n
    elif reg == POS or reg == NEG:
        c = mp[MP_CPOS] if reg == POS else mp[MP_CNEG]
        v, d1, d2, d3 = _fsum(coef, reg, t)
        h, hd, hdd, hddd, e = _hom(s, seg[2], seg[3], mp)
        x = c + v + h
        xd = d1 + hd
        xdd = d2 + hdd
        n = _gfun(reg, t, x, xd, xdd, coef, mp, out)
        # contact regions have one event function: out[6], out[7] hold q = mean/kappa + P(t) and
        # the decay factor e^{-D s/2} for _pos_safe_step
        out[6] = mp[MP_QS] + v
        out[7] = e
        out[10] = d3 + hddd
        if mp[MP_HOMTYPE] == 0.0:
            out[11] = mp[MP_M4P if reg == POS else MP_M4N] + mp[MP_KAPPA] * mp[MP_KAPPA] * seg[8] * e
        else:
            out[11] = np.inf
        return n
    else:
        c = mp[MP_BETA] if reg == SPOS else -mp[MP_BETA]
        v, d1, d2, d3 = _fsum(coef, reg, t)
        x = c + v
        xd = d1
        xdd = d2
        n = _gfun(reg, t, x, xd, xdd, coef, mp, out)
        out[10] = d3
        out[11] = np.inf
        return n


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _start(reg, t0, x0, v0, seg, coef, mp, out):
    """Fit a new segment (:func:`_init_seg`) and store its state at t0 as :func:`_probe` would.

    At the segment start x, x' are the given values and x'' follows from the constants
    (free flight: P''(t0) + delta^2 B; contact: P''(t0) + h''(0)), so no closed-form evaluation
    beyond the fit's own Fourier sum is needed.
    """
    seg[0] = t0
    seg[1] = x0
    seg[5] = v0
    if reg == FREE:
        v, d1, d2, _ = _fsum(coef, 0, t0)
        seg[4] = v
        delta = mp[MP_DELTA]
        B = (mp[MP_P1] + d1 - v0) / delta
        seg[3] = B
        xdd = d2 + delta * delta * B
    elif reg == POS or reg == NEG:
        v, d2 = _init_seg(reg, t0, x0, v0, seg, coef, mp)
        A = seg[2]
        B = seg[3]
        ht = mp[MP_HOMTYPE]
        if ht == 0.0:
            a = mp[MP_A]
            om = mp[MP_OM]
            A1 = -a * A + om * B
            B1 = -a * B - om * A
            hdd = -a * A1 + om * B1
        elif ht == 1.0:
            hdd = mp[MP_R1] * mp[MP_R1] * A + mp[MP_R2] * mp[MP_R2] * B
        else:
            r = mp[MP_R1]
            hdd = 2.0 * r * B + r * r * A
        xdd = d2 + hdd
        n = _gfun(reg, t0, x0, v0, xdd, coef, mp, out)
        out[6] = mp[MP_QS] + v  # as in _probe
        out[7] = 1.0
        return n
    else:
        return _probe(reg, t0, seg, coef, mp, out)
    return _gfun(reg, t0, x0, v0, xdd, coef, mp, out)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _herm(f0, d0, e0, f1, d1, e1, h):
    """Coefficients c0..c5 (in u = (t - ta) / h) of the quintic Hermite interpolant of f, f', f'' at both step ends."""
    c1 = h * d0
    c2 = 0.5 * h * h * e0
    A = f1 - (f0 + c1 + c2)
    B = h * d1 - (c1 + 2.0 * c2)
    C = h * h * e1 - 2.0 * c2
    c3 = 10.0 * A - 4.0 * B + 0.5 * C
    c4 = -15.0 * A + 7.0 * B - C
    c5 = 6.0 * A - 3.0 * B + 0.5 * C
    return f0, c1, c2, c3, c4, c5


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _hroot(c0, c1, c2, c3, c4, c5, der, u, lo, hi):
    """Root in (lo, hi) of the Hermite polynomial (der = 0) or of its derivative (der = 1).

    The function is assumed negative just after ``lo`` and positive at ``hi`` (one sign change);
    safeguarded Newton from ``u`` (inside (lo, hi)).  Converged when the Newton step is below 1e-5
    with the function rising (the root sought; a flat start at a segment boundary, f ~ 0 with
    f' < 0, is not it); the returned u - f/f' is then within ~C 1e-10 of the polynomial's root
    (C = f''/2f'), at or below its interpolation error: a first iterate of the closed-form
    Halley step of _root, which is exact to rounding from ~1e-7 tau off.
    Used only as a first iterate (of :func:`_root`, where the true closed form takes over, and of
    the minimum bookkeeping), so its accuracy (the interpolation error) never enters a result.
    """
    for _ in range(60):
        if der == 0:
            f = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
            df = c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
        else:
            f = c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
            df = 2.0 * c2 + u * (6.0 * c3 + u * (12.0 * c4 + u * 20.0 * c5))
        if f < 0.0:
            lo = u
        else:
            hi = u
        if df != 0.0:
            du = f / df
            if abs(du) <= 1e-5 and df > 0.0:
                # converged; tested before the bracket check, since a Newton step below the
                # resolution of u lands on the bracket end (u itself) and would be taken for a
                # failed step (measured: ~10 iterations per call instead of ~4 on the map)
                return _mn(_mx(u - du, lo), hi)
            un = u - du
        else:
            un = 0.5 * (lo + hi)
        if not (lo < un < hi):
            un = 0.5 * (lo + hi)
        if hi - lo <= 1e-12:
            return un
        u = un
    return u


@njit(cache=True, fastmath=False, error_model="numpy")
def _bern_max(c0, c1, c2, c3, c4, c5, um):
    """Upper bound of the quintic c0 + c1 u + ... + c5 u^5 on [0, 1] (rigorous in exact arithmetic).

    The largest Bernstein coefficient of the two pieces [0, um] and [um, 1] (de Casteljau
    subdivision at um; convex-hull property of the Bernstein form).  Split at the interpolant's
    maximum the bound is the maximum itself plus a second-order term.
    """
    b0 = c0
    b1 = c0 + 0.2 * c1
    b2 = c0 + 0.4 * c1 + 0.1 * c2
    b3 = c0 + 0.6 * c1 + 0.3 * c2 + 0.1 * c3
    b4 = c0 + 0.8 * c1 + 0.6 * c2 + 0.4 * c3 + 0.2 * c4
    b5 = c0 + c1 + c2 + c3 + c4 + c5
    v = 1.0 - um
    m = _mx(b0, b5)
    # level 1
    a0 = v * b0 + um * b1
    a1 = v * b1 + um * b2
    a2 = v * b2 + um * b3
    a3 = v * b3 + um * b4
    a4 = v * b4 + um * b5
    m = _mx(_mx(m, a0), a4)
    # level 2
    a0 = v * a0 + um * a1
    a1 = v * a1 + um * a2
    a2 = v * a2 + um * a3
    a3 = v * a3 + um * a4
    m = _mx(_mx(m, a0), a3)
    # level 3
    a0 = v * a0 + um * a1
    a1 = v * a1 + um * a2
    a2 = v * a2 + um * a3
    m = _mx(_mx(m, a0), a2)
    # level 4
    a0 = v * a0 + um * a1
    a1 = v * a1 + um * a2
    m = _mx(_mx(m, a0), a1)
    # level 5: the value at um
    return _mx(m, v * a0 + um * a1)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _secant(a, b, fa, fb):
    """Secant (regula falsi) point of a bracket, the first Newton iterate of :func:`_root`."""
    den = fb - fa
    if den == 0.0:
        return 0.5 * (a + b)
    return a - fa * (b - a) / den


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _root(reg, idx, a, b, fa, seg, coef, mp, buf, ta_guess):
    """Root of out[idx] (derivative out[idx+1]) in [a, b]: Newton / Halley with bisection safeguard.

    ``fa`` gives the sign of the function at ``a`` (the bracket must have a single sign change);
    ``ta_guess`` is the first iterate if inside (a, b) (else the midpoint).  The
    returned time is within ~4 ulp of the root and on the far side of it (where the function
    has the sign opposite to ``fa``), so that the state there already belongs to the new region.
    Iterates are biased by half the time resolution towards the far side.  For x' (idx = 1, with
    x^(3) = out[10]) and the displacement event functions (idx = 3, 6, with g'' = out[idx+2]) the
    step is Halley's (cubic convergence: the first iterates of :func:`_crossing`, 1e-7 - 1e-11 tau
    off on the benchmark map, are exact to rounding after one step; Newton needed a third
    evaluation from 1e-8 tau in free flight).
    On return ``buf`` holds the state at the returned time if ``buf[9]`` equals it.

    Taylor state (displacement event functions in free flight or underdamped contact): when the
    last Halley step d from an evaluation at t satisfies M4 |d|^3 <= 6e-17 (M4 = 1.01 out[11]
    bounds |x^(4)| over [t, t + d]; also |d| max(delta, a) <= 1e-3 so that the decay factors
    change by < 0.1 %), the state at t + d is the Taylor polynomial x + x' d + x'' d^2/2 + x^(3) d^3/6,
    x' + x'' d + x^(3) d^2/2, x'' + x^(3) d instead of a new evaluation.  Its error, below
    M4 |d|^4 / 24 in x and 1e-17 in x', is under the rounding of the closed form itself
    (~1e-17 rad in x, ~1e-15 in x'); x'' (error <= M4 d^2 / 2) only enters the Hermite
    interpolant of the minimum search, a first iterate.  The far-side and convergence tests use
    the event functions of that state (:func:`_gfun`, boundaries evaluated directly), as for an
    evaluation.  Checked: same events, amplitudes to 1e-12 rad over periods 0-2 at all 4096 points
    of the benchmark map, and the solve_ivp tests.
    """
    sgn = 1.0 if fa < 0.0 else -1.0  # oriented so that f(lo) < 0 < f(hi)
    lo = a
    hi = b
    tol = 4.0 * 2.220446049250313e-16 * _mx(1.0, abs(b))
    t = 0.5 * (a + b)
    if ta_guess > a and ta_guess < b:
        t = ta_guess
    dx_old = hi - lo
    halley = idx == 1 or idx == 3 or idx == 6
    taylor = (idx == 3 or idx == 6) and (reg == FREE or reg == POS or reg == NEG)
    rate = _mx(mp[MP_DELTA], mp[MP_A])
    for _ in range(200):
        _probe(reg, t, seg, coef, mp, buf)
        f = sgn * buf[idx]
        df = sgn * buf[idx + 1]
        if f >= 0.0:
            hi = t
        else:
            lo = t
        if hi - lo <= tol:
            return hi
        if df != 0.0 and abs(f) <= tol * abs(df):
            # Newton converged (the step is below the time resolution): return the first point
            # on the far side of the root, stepping up in ulp-sized increments
            if f >= 0.0:
                return t
            step = _mx(0.5 * tol, -f / df + 0.5 * tol) if df > 0.0 else tol
            for _k in range(8):
                t = _mn(hi, t + step)
                _probe(reg, t, seg, coef, mp, buf)
                if sgn * buf[idx] >= 0.0:
                    return t
                step = 2.0 * tol if _k == 0 else 2.0 * step
            return hi
        if df != 0.0:
            nd = -f / df
            tn = t + nd + 0.5 * tol
            if halley:
                d2f = sgn * (buf[10] if idx == 1 else buf[idx + 2])
                den = 1.0 + 0.5 * nd * d2f / df
                if 0.5 < den < 2.0:
                    tn = t + nd / den + 0.5 * tol
            d = tn - t
            if taylor and lo < tn < hi and 1.01 * buf[11] * abs(d) ** 3 <= 6e-17 and abs(d) * rate <= 1e-3:
                x0 = buf[0]
                v0 = buf[1]
                a0 = buf[2]
                j0 = buf[10]
                x1 = x0 + d * (v0 + d * (0.5 * a0 + d * (j0 / 6.0)))
                v1 = v0 + d * (a0 + d * (0.5 * j0))
                a1 = a0 + d * j0
                _gfun(reg, tn, x1, v1, a1, coef, mp, buf)
                f1 = sgn * buf[idx]
                df1 = sgn * buf[idx + 1]
                if f1 >= 0.0 and abs(f1) <= tol * abs(df1):
                    buf[10] = j0
                    buf[11] = np.inf  # (no Taylor step from this state)
                    return tn
                # not converged: evaluate at tn as usual (buf is rewritten there)
        else:
            tn = 0.5 * (lo + hi)
        if not (lo < tn < hi) or abs(tn - t) > 0.5 * dx_old:
            tn = 0.5 * (lo + hi)
        dx_old = abs(tn - t)
        t = tn
    return hi


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _crossing(reg, j, ta, tb, ga, gda, gdda, gb, gdb, gddb, tol, seg, coef, mp, buf, ext):
    """Earliest crossing of event function j from <= 0 to > tol in [ta, tb], with grazing detection.

    The step is short enough that g' changes sign at most once in it.  Cases:

    * g has a minimum inside: a crossing exists iff g(tb) > tol, and it is the only sign change
      after ta (g falls, then rises through zero), so [ta, tb] is a valid bracket;
    * g has a maximum inside and g(tb) > tol: the only sign change is on the rising part;
    * g has a maximum inside and g(tb) <= tol: a graze (crossing and return inside the step) is
      possible; it is ruled out by the concave tangent-line bound, in free flight by a rigorous
      bound (below), or else by locating the extremum (root of g') and testing its value;
    * monotonic: a crossing iff g(tb) > tol.

    Free-flight graze bound: the quintic Hermite interpolant H of g on the step obeys
    |g - H| <= M6 h^6 / 46080 (the Hermite remainder g^(6)(xi) / 6! (t - ta)^3 (t - tb)^3), with
    M6 = sum_k w_k^6 (|X_k| + |G_k|) + delta^6 |B| >= |g^(6)| from the closed form
    (x = x0 + p1 s + P(t) - P(t0) + B expm1(-delta s)); max H <= the largest Bernstein coefficient
    of H split at its maximum (:func:`_bern_max`).  If that plus the remainder, max(g_a, 0) (the
    interpolated g_a is clipped at 0) and 1e-14 sum |c_j| (rounding) is below -tol, g < -tol on
    the step and no closed-form evaluation is needed.  On the benchmark map this removes ~95 % of
    the free-flight extremum evaluations (~0.9 per event).

    First iterates come from the quintic Hermite interpolant of g, g', g'' at the step ends
    (error ~h^6 g^(6) / 46080, ~1e-11 rad in free flight, ~1e-8 relative in contact), so the
    closed-form Newton iteration of :func:`_root` needs two evaluations per root instead of ~6.
    At the start of a segment g(ta) is ~0 by construction; then the sign of g just after ta is
    that of g'(ta).  Returns +inf when there is no event.
    """
    idx = 3 + 3 * j
    # g(ta) >= 0 only at a segment start on the boundary just crossed: the sign after ta is sign(g'(ta))
    # (g'(ta) must exceed a noise tolerance: after a loss of contact from the stuck state g, g' and
    # g'' all vanish at ta and the rounding of g'(ta) must not count as leaving)
    start_out = ga >= 0.0 and gda > mp[MP_TOLV]
    if start_out:
        return ta
    h = tb - ta
    maxin = gda > 0.0 and gdb < 0.0
    if gb <= tol:
        if not maxin:
            return np.inf  # monotonic or a minimum inside, no crossing at the end
        # maximum inside: the tangent lines bound a concave g from above; skip if clearly negative
        if _mn(ga + 1.5 * gda * h, gb - 1.5 * gdb * h) < 0.0:
            return np.inf
        c0, c1, c2, c3, c4, c5 = _herm(_mn(ga, 0.0), gda, gdda, gb, gdb, gddb, h)
        # root of g' (positive before, negative after): the Hermite derivative with flipped sign
        um = _hroot(-c0, -c1, -c2, -c3, -c4, -c5, 1, _secant(0.0, 1.0, -gda, -gdb), 0.0, 1.0)
        if reg == FREE:
            d6 = mp[MP_DELTA] ** 6
            h6 = (h * h * h) ** 2
            eb = (mp[MP_M6P if j == 0 else MP_M6N] + d6 * abs(seg[3])) * h6 / 46080.0
            eb += _mx(ga, 0.0) + 1e-14 * (abs(c0) + abs(c1) + abs(c2) + abs(c3) + abs(c4) + abs(c5))
            if _bern_max(c0, c1, c2, c3, c4, c5, um) + eb < -tol:
                return np.inf
        tm = _root(reg, idx + 1, ta, tb, gda, seg, coef, mp, buf, ta + um * h)
        if buf[9] != tm:
            _probe(reg, tm, seg, coef, mp, buf)
        gm = buf[idx]
        if (reg == FREE and j == 1 and mp[MP_HASGN] == 0.0) or (reg == POS and mp[MP_HASGP] == 0.0):
            # with a flat boundary this maximum of g = -(x - b) is a minimum of x as well
            ext[0] = tm
            ext[1] = buf[0]
        if gm > tol:
            ur = _hroot(c0, c1, c2, c3, c4, c5, 0, 0.5 * um, 0.0, um)
            return _root(reg, idx, ta, tm, -1.0, seg, coef, mp, buf, ta + ur * h)
        return np.inf
    # a crossing in the step: the only sign change after ta (see above).  First iterate: the
    # first of u = 1/4, 1/2, 3/4, 1 where the interpolant is positive brackets its sign change
    # (Newton from u = 1 took ~6 iterations: the crossing is often early in a long free step)
    c0, c1, c2, c3, c4, c5 = _herm(_mn(ga, 0.0), gda, gdda, gb, gdb, gddb, h)
    lo = 0.0
    flo = c0
    hi = 1.0
    fhi = gb
    for k in range(1, 4):
        u = 0.25 * k
        f = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
        if f > 0.0:
            hi = u
            fhi = f
            break
        lo = u
        flo = f
    u0 = _secant(lo, hi, flo, fhi)
    if not (lo < u0 < hi):
        u0 = 0.5 * (lo + hi)
    ur = _hroot(c0, c1, c2, c3, c4, c5, 0, u0, lo, hi)
    return _root(reg, idx, ta, tb, -1.0, seg, coef, mp, buf, ta + ur * h)


@njit(cache=True, fastmath=False, error_model="numpy")
def _pos_safe_step(sa, qa, env, ga, S1, om, a, phi, tol, dt_max):
    """Length of a step from local time ``sa`` of an underdamped positive contact with a flat
    boundary over which a contact exit is impossible (0 if none of the certificates below holds).

    In this case x = beta + q(tau) + h(s), q = mean/kappa + P(tau) (P the particular solution of
    row 1, |P'| <= S1 = sum_k w_k |X_k| exactly), h = rho e^{-a s} sin(w s + phi), and the event
    function is g = b_pos - x = -(q + h).  Given q_a = q(ta), env = rho e^{-a sa} >= |h(s)| for
    s >= sa and g_a = g(ta) <= tol, every bound below is a strict inequality of the exact
    functions on the whole step [ta, ta + dt]:

    * envelope: q >= q_a - S1 dt > env >= |h|, so g < 0 (the decayed oscillation of a lasting contact);
    * phase window: with th = asin(0.8 q_a / env) and the phase u = w s + phi (mod 2 pi) of h at ta,
      a step that ends at phase pi + th (from u < pi + th) or 3 pi + th (from u >= 3 pi / 2) has
      h >= 0 on its phases in [0, pi] (mod 2 pi) and h >= -env sin(th) on those in [pi, pi + th],
      so g <= -(q_a - S1 dt - env sin th) < 0 if that is positive (tested with sin(th + eps) <= r + eps); the part [u, 2 pi] of a step from
      u >= 3 pi / 2 has h' = rho e^{-a s} (w cos - a sin) >= env (1 - a (2 pi - u) / w) w cos(u) > S1
      >= |q'|, so g decreases there from g_a <= tol (a bounce: from the entry to the far side of
      the oscillation, the exit comes only after phase pi + th).

    All margins exceed rounding: phases are widened by eps = 1e-9 + 1e-15 |w s + phi| rad (the
    rounding of w s is ~1e-16 |w s|), bounds on g must be below -2 tol (tol = 1e-12 beta, against
    ~1e-18 rad rounding of q, h), and a crossing is an event only above +tol.  Such a step needs no
    event search; its end state is evaluated as usual, so the trajectory is unchanged (only the
    step points move).  Checked on the 64 x 64 benchmark map (same events as without these steps
    over periods 0-2 at all 4096 points; amplitudes to 1e-12 rad) and by the tests against solve_ivp.
    """
    margin = 2.0 * tol
    best = 0.0
    if qa - env > margin:
        best = dt_max if S1 <= 0.0 else _mn(dt_max, 0.9 * (qa - env - margin) / S1)
        if best >= dt_max:
            return best
    if qa <= margin or env <= 0.0:
        return best
    r = 0.8 * qa / env
    if r >= 1.0:
        return best
    th = r  # end phase pi + r: sin(r) <= r, so every bound below holds (asin(r) - r < 1 % of r here)
    psi = om * sa + phi
    eps = 1e-9 + 1e-15 * abs(psi)
    u = psi - TWO_PI * math.floor(psi / TWO_PI)
    down = False
    if u + eps < math.pi + th:
        dpsi = math.pi + th - u
    elif u >= 1.5 * math.pi + eps and u < TWO_PI:
        dpsi = 3.0 * math.pi + th - u
        down = True
    else:
        return best
    dt = _mn(dpsi / om, dt_max)
    if dt <= best:
        return best
    if qa - S1 * dt - env * (r + eps) <= margin:  # sin(th + eps) <= sin(th) + eps
        return best
    if down:
        fac = 1.0 - a * (TWO_PI - u + eps) / om
        if not (ga <= tol and fac > 0.0 and env * fac * om * math.cos(u - eps) > S1 * (1.0 + 1e-9)):
            return best
    return dt


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _xmin_at(reg, tm, lo, hi, hh, seg, coef, mp, buf):
    """Value of a local minimum of x near the estimate tm (x' < 0 at lo, > 0 at hi).

    One evaluation at tm; if the Newton step -x'/x'' there is below 1e-6 of the step the value
    is corrected by -x'^2 / (2 x'') (error third order in the time error), else the root of x'
    is refined by :func:`_root` (the smaller of both values is returned).
    """
    _probe(reg, tm, seg, coef, mp, buf)
    xm = buf[0]
    xdm = buf[1]
    xddm = buf[2]
    if xddm > 0.0 and abs(xdm) <= 1e-6 * hh * xddm:
        return xm - 0.5 * xdm * xdm / xddm
    t2 = _root(reg, 1, lo, hi, -1.0, seg, coef, mp, buf, tm - xdm / xddm if xddm != 0.0 else tm)
    if buf[9] != t2:
        _probe(reg, t2, seg, coef, mp, buf)
    return _mn(xm, buf[0])


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _bval(which, t, coef, mp):
    """Boundary b_pos (which=1) or b_neg (which=2) and its derivative at t."""
    if which == 1:
        if mp[MP_HASGP] != 0.0:
            v, d1, _, _ = _fsum(coef, 5, t)
        else:
            v, d1 = 0.0, 0.0
        return mp[MP_BETA] + v, d1
    if mp[MP_HASGN] != 0.0:
        v, d1, _, _ = _fsum(coef, 6, t)
    else:
        v, d1 = 0.0, 0.0
    return -mp[MP_BETA] + v, d1


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _force(which, t, coef, mp):
    """R(t) = f - b'' - delta b' on the positive (which=1) or negative (which=2) flank."""
    v, _, _, _ = _fsum(coef, 7 if which == 1 else 8, t)
    return mp[MP_MEAN] + v


@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _impact(which, t, vrel, coef, mp, st):
    """Impact law Eq. 50 on flank ``which`` at t with approach relative velocity vrel.

    Writes the new (region, x, v, kind) into st[0:4]; sticks (Zeno limit, velocity threshold)
    when the rebound relative speed is below the threshold and the contact force holds.
    """
    b, bd = _bval(which, t, coef, mp)
    vpost = -mp[MP_E] * vrel  # relative velocity after the impact
    R = _force(which, t, coef, mp)
    st[1] = b
    if which == 1:
        if abs(vpost) <= mp[MP_VSTICK] and R > 0.0:
            st[0] = SPOS
            st[2] = bd
            st[3] = EV_STICK_POS
        else:
            st[0] = FREE
            st[2] = bd + vpost
            st[3] = EV_IMPACT_POS
    else:
        if abs(vpost) <= mp[MP_VSTICK] and R < 0.0:
            st[0] = SNEG
            st[2] = bd
            st[3] = EV_STICK_NEG
        else:
            st[0] = FREE
            st[2] = bd + vpost
            st[3] = EV_IMPACT_NEG


@njit(cache=True, fastmath=False, error_model="numpy", nogil=True)
def simulate_kernel(
    mp,
    coef,
    n_periods,
    tau0,
    init_mode,
    x_init,
    v_init,
    sample_tau,
    max_events,
    amp,
    far,
    minx_out,
    samp_x,
    samp_v,
    ev_tau,
    ev_kind,
    loss_tau,
    counters,
):
    """Exact event-driven simulation of one parameter point over n_periods forcing periods.

    Outputs are written into the preallocated arrays.  counters[0] = number of events,
    counters[1] = number of contact losses from the positive flank, counters[2] = status
    (0 ok, 1 event budget exhausted), counters[3] = number of scan steps, counters[4] = number of
    closed-form evaluations.
    """
    # work arrays and parameters as unmanaged views (no reference counting in the helpers);
    # the owners (arguments and the arrays allocated here) outlive the loop below
    mp_own = np.ascontiguousarray(mp)
    coef_own = np.ascontiguousarray(coef)
    mp = _unmanaged(mp_own)
    coef = _unmanaged(coef_own)
    work = np.zeros(10 + 3 * 12 + 4 + 2)
    seg = _unmanaged(work[0:10])
    buf = _unmanaged(work[10:22])
    bufa = _unmanaged(work[22:34])
    bufe = _unmanaged(work[34:46])
    st = _unmanaged(work[46:50])
    beta = mp[MP_BETA]
    impact_mode = mp[MP_MODE] == 1.0
    t = tau0
    # ---------------- initial state ----------------
    bp, bpd = _bval(1, t, coef, mp)
    bn, bnd = _bval(2, t, coef, mp)
    n_ev = 0
    n_loss = 0
    cap_ev = ev_tau.shape[0]
    cap_loss = loss_tau.shape[0]
    if init_mode == 0:  # default: resting on the positive flank
        if impact_mode:
            if _force(1, t, coef, mp) > 0.0:
                reg = SPOS
            else:
                reg = FREE
            x = bp
            v = bpd
        else:
            reg = POS
            x = bp + mp[MP_MEAN] / mp[MP_KAPPA]
            v = bpd
    else:
        x = x_init
        v = v_init
        if impact_mode:
            if x >= bp and v - bpd >= 0.0:
                _impact(1, t, v - bpd, coef, mp, st)
                reg = int(st[0])
                x = st[1]
                v = st[2]
            elif x <= bn and v - bnd <= 0.0:
                _impact(2, t, v - bnd, coef, mp, st)
                reg = int(st[0])
                x = st[1]
                v = st[2]
            else:
                reg = FREE
                x = min(max(x, bn), bp)
        else:
            if x > bp:
                reg = POS
            elif x < bn:
                reg = NEG
            else:
                reg = FREE
    _init_seg(reg, t, x, v, seg, coef, mp)
    tol_h = mp[MP_TOLH]
    tol_r = mp[MP_TOLR]
    dt_free = mp[MP_DTFREE]
    dt_con = mp[MP_DTCON]
    nsamp = sample_tau.shape[0]
    isamp = 0
    # bounded steps in positive contact: only with no boundary profile (then x > beta there, so
    # the period minimum cannot come from inside the contact) and an underdamped contact
    bound_step = mp[MP_HASGP] == 0.0 and mp[MP_HOMTYPE] == 0.0
    while isamp < nsamp and sample_tau[isamp] < tau0:
        isamp += 1
    period = 0
    t_next = tau0 + 1.0
    if impact_mode and reg == SNEG:
        far[0] = True
    ga = np.zeros(2)
    gda = np.zeros(2)
    gdda = np.zeros(2)
    gb = np.zeros(2)
    gdb = np.zeros(2)
    gddb = np.zeros(2)
    ext = _unmanaged(work[50:52])
    nev = _probe(reg, t, seg, coef, mp, bufa)
    for j in range(nev):
        ga[j] = bufa[3 + 3 * j]
        gda[j] = bufa[4 + 3 * j]
        gdda[j] = bufa[5 + 3 * j]
    xa = bufa[0]
    xda = bufa[1]
    xdda = bufa[2]
    qa = bufa[6]  # contact: q and decay factor at ta (see _probe)
    ea = bufa[7]
    minx = xa
    ta = t
    status = 0
    nsteps = 0
    dt_cap = np.inf  # step cap after a rejected free-flight step (several extrema in it)
    # after a safe step that reached its end phase pi + th the next one would start outside the
    # windows: skip the attempt (and the first-order bound, ~1 dt_con) for one step
    after_safe = False
    flat = mp[MP_HASGP] == 0.0 and mp[MP_HASGN] == 0.0
    while True:
        nsteps += 1
        dt = dt_free if (reg == FREE or reg == SPOS or reg == SNEG) else dt_con
        safe = False  # the step is proven free of events (no event search)
        if reg == POS and bound_step and not after_safe:
            # rigorous no-crossing step: |g'| <= sum_k w_k |X_k| + sqrt(kappa) |hom| envelope
            m1 = mp[MP_SUMW1] + seg[6] * ea
            if m1 > 0.0:
                dtb = -0.9 * ga[0] / m1
                if dtb > dt:
                    dt = _mn(dtb, dt_free)
            # phase-window / envelope certificates (a bounce in ~2 steps instead of ~6)
            dts = _pos_safe_step(
                ta - seg[0], qa, seg[8] * ea, ga[0], mp[MP_SUMW1], mp[MP_OM], mp[MP_A], seg[9], tol_h, dt_free
            )
            if dts >= dt:
                dt = dts
                safe = True
        after_safe = False
        tb = ta + _mn(dt, dt_cap)
        if tb >= t_next:
            tb = t_next
        if isamp < nsamp and sample_tau[isamp] <= tb:
            tb = sample_tau[isamp]
        uncut = tb == ta + dt
        nev = _probe(reg, tb, seg, coef, mp, buf)
        for j in range(nev):
            gb[j] = buf[3 + 3 * j]
            gdb[j] = buf[4 + 3 * j]
            gddb[j] = buf[5 + 3 * j]
        if reg == FREE and tb - ta > 1e-9:
            # a free-flight step is long (1/16 period): near H_crit x' ~ 0 and x'' = f - delta x'
            # changes sign twice within ~0.05 period, so g' may change sign more than once in a step
            # and a crossing-and-return would be invisible to the extremum test of _crossing.
            # Count the sign changes of the Hermite g_j' on 8 sub-intervals; with two or more,
            # retry with the step cut after the sub-interval of the first one
            # (with flat boundaries g_1' = -g_0': one count serves both; the signs of h g' are compared)
            # A Bernstein form of the quartic h g' with at most one sign variation has at most one
            # root in the step (Descartes' rule for the Bernstein basis), so the sampling is skipped
            # (on the benchmark map ~99 % of the free steps); the decisions are the same.
            u_cut = 2.0
            for j in range(1 if flat else nev):
                c0, c1, c2, c3, c4, c5 = _herm(ga[j], gda[j], gdda[j], gb[j], gdb[j], gddb[j], tb - ta)
                if _sign_var5(c1, c1 + 0.5 * c2, c1 + c2 + 0.5 * c3, c1 + 1.5 * c2 + 1.5 * c3 + c4, (tb - ta) * gdb[j]) <= 1:
                    continue
                nch = 0
                dl = gda[j]
                for k in range(1, 9):
                    u = k / 8.0
                    dr = gdb[j] if k == 8 else c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
                    if (dl < 0.0 and dr > 0.0) or (dl > 0.0 and dr < 0.0):
                        nch += 1
                        if nch == 1:
                            u1 = u
                        elif nch == 2:
                            u_cut = _mn(u_cut, u1 if u1 < u else 0.5 * u)
                    dl = dr
            if u_cut < 1.0:
                dt_cap = (tb - ta) * u_cut
                continue
        dt_cap = np.inf
        xb = buf[0]
        xdb = buf[1]
        xddb = buf[2]
        t_ev = np.inf
        j_ev = -1
        ext[0] = -np.inf
        tol = tol_r if (reg == SPOS or reg == SNEG) else tol_h
        for j in range(0 if safe else nev):
            te = _crossing(
                reg, j, ta, tb, ga[j], gda[j], gdda[j], gb[j], gdb[j], gddb[j], tol, seg, coef, mp, bufa, ext
            )
            if te < t_ev:
                t_ev = te
                j_ev = j
                if bufa[9] == te:
                    for k in range(12):  # the root search ended with an evaluation at the event
                        bufe[k] = bufa[k]
                else:
                    bufe[9] = np.nan
        if j_ev >= 0:
            # state at the event from the old segment
            if bufe[9] != t_ev:
                _probe(reg, t_ev, seg, coef, mp, bufe)
            xe = bufe[0]
            ve = bufe[1]
            xdde = bufe[2]
            t_hi = t_ev
        else:
            xe = xb
            ve = xdb
            xdde = xddb
            t_hi = tb
        # ---- disconnection bookkeeping: min of x over [ta, t_hi], interior minima by x' = 0
        if xe < minx:
            minx = xe
        hh = t_hi - ta
        if reg == FREE and hh > 0.0:
            # free-flight steps are long (1/16 period): x' may change sign several times in one
            # (a flight that barely leaves the flank, x' ~ 0).  Every sign change - to + of the
            # Hermite x' on 8 sub-intervals is a minimum candidate; it is evaluated (one closed-form
            # evaluation plus the Newton correction -x'^2 / (2 x''), error third order) when the
            # interpolant (error < ~1e-10 rad at this step) puts it within 1e-9 rad of the minimum
            c0, c1, c2, c3, c4, c5 = _herm(xa, xda, xdda, xe, ve, xdde, hh)
            margin = 1e-9 + 1e-6 * (abs(c3) + abs(c4) + abs(c5))
            # skip the search when a rigorous lower bound of x on the step cannot lower minx: the
            # Bernstein bound of the interpolant minus its remainder bound (see _crossing; M6P
            # bounds the particular part of x^(6) as well) and a rounding margin
            h3 = hh * hh * hh
            eb = (mp[MP_M6P] + mp[MP_DELTA] ** 6 * abs(seg[3])) * h3 * h3 / 46080.0
            eb += 1e-14 * (abs(c0) + abs(c1) + abs(c2) + abs(c3) + abs(c4) + abs(c5))
            skip = -_bern_max(-c0, -c1, -c2, -c3, -c4, -c5, 0.5) - eb >= minx
            ul = 0.0
            dl = c1
            for k in range(1, 0 if skip else 9):
                ur = k / 8.0
                dr = hh * ve if k == 8 else c1 + ur * (2.0 * c2 + ur * (3.0 * c3 + ur * (4.0 * c4 + ur * 5.0 * c5)))
                if dl < 0.0 and dr > 0.0:
                    um = _hroot(c0, c1, c2, c3, c4, c5, 1, _secant(ul, ur, dl, dr), ul, ur)
                    pm = c0 + um * (c1 + um * (c2 + um * (c3 + um * (c4 + um * c5))))
                    if pm <= minx + margin:
                        xm = _xmin_at(reg, ta + um * hh, ta + ul * hh, ta + ur * hh, hh, seg, coef, mp, bufa)
                        if xm < minx:
                            minx = xm
                ul = ur
                dl = dr
        elif not safe and xda < 0.0 and ve > 0.0 and hh > 0.0 and _mx(xa + 1.5 * xda * hh, xe - 1.5 * ve * hh) <= minx:
            # (a safe step keeps x > beta, see _pos_safe_step: its minimum cannot enter a_k)
            # a local minimum inside a short (contact) step: refine it unless the tangent-line
            # lower bound (convex x) shows it cannot lower the period minimum
            if ta <= ext[0] <= t_hi:
                xm = ext[1]  # found by the event search in this step
            else:
                c0, c1, c2, c3, c4, c5 = _herm(xa, xda, xdda, xe, ve, xdde, hh)
                um = _hroot(c0, c1, c2, c3, c4, c5, 1, _secant(0.0, 1.0, xda, ve), 0.0, 1.0)
                xm = _xmin_at(reg, ta + um * hh, ta, t_hi, hh, seg, coef, mp, bufa)
            if xm < minx:
                minx = xm
        if j_ev >= 0:
            # ---- transition
            kind = 0
            if reg == FREE:
                if j_ev == 0:
                    if impact_mode:
                        bp, bpd = _bval(1, t_ev, coef, mp)
                        _impact(1, t_ev, max(ve - bpd, 0.0), coef, mp, st)
                        reg = int(st[0])
                        xe = st[1]
                        ve = st[2]
                        kind = int(st[3])
                    else:
                        reg = POS
                        kind = EV_ENTER_POS
                else:
                    far[period] = True
                    if impact_mode:
                        bn, bnd = _bval(2, t_ev, coef, mp)
                        _impact(2, t_ev, min(ve - bnd, 0.0), coef, mp, st)
                        reg = int(st[0])
                        xe = st[1]
                        ve = st[2]
                        kind = int(st[3])
                    else:
                        reg = NEG
                        kind = EV_ENTER_NEG
            elif reg == POS:
                reg = FREE
                kind = EV_LEAVE_POS
            elif reg == NEG:
                reg = FREE
                kind = EV_LEAVE_NEG
            elif reg == SPOS:
                reg = FREE
                kind = EV_LOSS_POS
                bp, bpd = _bval(1, t_ev, coef, mp)
                if mp[MP_PERT] != 0.0:
                    xe = bp - mp[MP_S]
                    ve = bpd + mp[MP_V]
                else:
                    xe = bp
                    ve = bpd
                if xe < minx:
                    minx = xe
            else:
                reg = FREE
                kind = EV_LOSS_NEG
                bn, bnd = _bval(2, t_ev, coef, mp)
                xe = bn
                ve = bnd
            if kind == EV_LEAVE_POS or kind == EV_LOSS_POS:
                if n_loss < cap_loss:
                    loss_tau[n_loss] = t_ev
                n_loss += 1
            if n_ev < cap_ev:
                ev_tau[n_ev] = t_ev
                ev_kind[n_ev] = kind
            n_ev += 1
            if n_ev >= max_events:
                status = 1
                break
            nev = _start(reg, t_ev, xe, ve, seg, coef, mp, bufa)
            for j in range(nev):
                ga[j] = bufa[3 + 3 * j]
                gda[j] = bufa[4 + 3 * j]
                gdda[j] = bufa[5 + 3 * j]
            xa = bufa[0]
            xda = bufa[1]
            xdda = bufa[2]
            qa = bufa[6]
            ea = bufa[7]
            ta = t_ev
            continue
        # ---- no event in (ta, tb]: stops
        while isamp < nsamp and sample_tau[isamp] <= tb:
            samp_x[isamp] = xb
            samp_v[isamp] = xdb
            isamp += 1
        if tb >= t_next:
            amp[period] = _mx(0.0, beta - minx)
            minx_out[period] = minx
            period += 1
            if period >= n_periods:
                break
            t_next = tau0 + (period + 1.0)
            minx = xb
        for j in range(nev):
            ga[j] = gb[j]
            gda[j] = gdb[j]
            gdda[j] = gddb[j]
        xa = xb
        xda = xdb
        xdda = xddb
        qa = buf[6]
        ea = buf[7]
        after_safe = safe and uncut
        ta = tb
    if status != 0:
        for k in range(period, n_periods):
            amp[k] = np.nan
            minx_out[k] = np.nan
    counters[0] = n_ev
    counters[1] = n_loss
    counters[2] = status
    counters[3] = nsteps
    counters[4] = int(seg[7])


@intrinsic
def _fetch_add(typingctx, arr, val):
    """Atomically add ``val`` to ``arr[0]`` (int64) and return the old value (numba intrinsic)."""
    sig = types.int64(arr, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.atomic_rmw("add", ary.data, args[1], "seq_cst")

    return sig, codegen


@njit(cache=True, fastmath=False, error_model="numpy")
def _batch_point(i, mp_all, coef_all, n_periods, tau0, max_events, amp_all, far_all, status_all):
    """Run :func:`simulate_kernel` for point i of a batch (default initial state, no dense output)."""
    amp = np.zeros(n_periods)
    far = np.zeros(n_periods, dtype=np.bool_)
    minx = np.zeros(n_periods)
    samp = np.zeros(0)
    sx = np.zeros(0)
    sv = np.zeros(0)
    evt = np.zeros(0)
    evk = np.zeros(0, dtype=np.int64)
    lt = np.zeros(0)
    cnt = np.zeros(5, dtype=np.int64)
    simulate_kernel(
        mp_all[i],
        coef_all[i],
        n_periods,
        tau0,
        0,
        0.0,
        0.0,
        samp,
        max_events,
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
    amp_all[i, :] = amp
    far_all[i, :] = far
    status_all[i] = cnt[2]


@njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def batch_kernel(mp_all, coef_all, n_periods, tau0, max_events, amp_all, far_all, status_all, chunk, n_threads):
    """Run :func:`simulate_kernel` for many parameter points in parallel, dynamically scheduled.

    One ``prange`` iteration per thread; each thread takes the next ``chunk`` points from a
    shared atomic counter until none are left.  The cost per point varies by ~10x over a map
    (permanent contact vs rattle) and the threads of a shared machine run at different speeds,
    so a static split leaves one thread idle while the other finishes its half.  ``n_threads``
    is ``numba.get_num_threads()`` of the caller (passed in: reading it here defeats caching).
    """
    n = mp_all.shape[0]
    nxt = np.zeros(1, dtype=np.int64)
    nthr = max(1, min(n_threads, n))
    chunk = max(1, chunk)
    for _w in prange(nthr):
        while True:
            i0 = _fetch_add(nxt, chunk)
            if i0 >= n:
                break
            for i in range(i0, min(n, i0 + chunk)):
                _batch_point(i, mp_all, coef_all, n_periods, tau0, max_events, amp_all, far_all, status_all)
