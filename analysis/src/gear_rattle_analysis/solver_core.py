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
MP_N = 27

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
def _fsum(coef, row, t):
    """Return sum_k Re(Y_k e^{i w_k t}) and its first two tau derivatives, w_k = 2 pi k."""
    tr = t - math.floor(t)
    th = TWO_PI * tr
    c1 = math.cos(th)
    s1 = math.sin(th)
    zr = 1.0
    zi = 0.0
    v = 0.0
    d1 = 0.0
    d2 = 0.0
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
    return v, d1, d2


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _hom(s, A, B, mp):
    """Homogeneous contact solution and two derivatives at local time s (roots of s^2 + D s + kappa)."""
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
        return e * (A * c + B * sn), e * (A1 * c + B1 * sn), e * (A2 * c + B2 * sn)
    elif ht == 1.0:
        r1 = mp[MP_R1]
        r2 = mp[MP_R2]
        e1 = math.exp(r1 * s)
        e2 = math.exp(r2 * s)
        return A * e1 + B * e2, r1 * A * e1 + r2 * B * e2, r1 * r1 * A * e1 + r2 * r2 * B * e2
    else:
        r = mp[MP_R1]
        e = math.exp(r * s)
        return (A + B * s) * e, (B + r * (A + B * s)) * e, (2.0 * r * B + r * r * (A + B * s)) * e


@njit(cache=True, fastmath=False, error_model="numpy")
def _init_seg(reg, t0, x0, v0, seg, coef, mp):
    """Fit the constants of the closed-form solution of region ``reg`` to x(t0) = x0, x'(t0) = v0."""
    seg[0] = t0
    seg[1] = x0
    seg[5] = v0
    if reg == FREE:
        v, d1, _ = _fsum(coef, 0, t0)
        seg[4] = v
        # x = x0 + p1 s + (P(t) - P(t0)) + B expm1(-delta s)  ->  x'(t0) = p1 + P'(t0) - delta B
        seg[3] = (mp[MP_P1] + d1 - v0) / mp[MP_DELTA]
    elif reg == POS or reg == NEG:
        c = mp[MP_CPOS] if reg == POS else mp[MP_CNEG]
        v, d1, _ = _fsum(coef, reg, t0)
        h0 = x0 - c - v
        hv0 = v0 - d1
        ht = mp[MP_HOMTYPE]
        if ht == 0.0:
            seg[2] = h0
            seg[3] = (hv0 + mp[MP_A] * h0) / mp[MP_OM]
            seg[6] = math.sqrt(seg[2] * seg[2] + seg[3] * seg[3]) * math.sqrt(mp[MP_KAPPA])
        elif ht == 1.0:
            r1 = mp[MP_R1]
            r2 = mp[MP_R2]
            A = (hv0 - r2 * h0) / (r1 - r2)
            seg[2] = A
            seg[3] = h0 - A
        else:
            seg[2] = h0
            seg[3] = hv0 - mp[MP_R1] * h0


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
            gv, gd1, gd2 = _fsum(coef, 5, t)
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
            gv, gd1, gd2 = _fsum(coef, 6, t)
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
    rv, rd1, rd2 = _fsum(coef, row, t)
    sg = -1.0 if reg == SPOS else 1.0
    out[3] = sg * (mp[MP_MEAN] + rv)
    out[4] = sg * rd1
    out[5] = sg * rd2
    return 1


@njit(cache=True, fastmath=False, error_model="numpy")
def _probe(reg, t, seg, coef, mp, out):
    """Evaluate the closed form of region ``reg`` at t: x, x', x'' and the event functions (see :func:`_gfun`).

    Returns the number of event functions of the region; counts one evaluation in seg[7].
    """
    s = t - seg[0]
    seg[7] += 1.0  # work counter (number of closed-form evaluations)
    if reg == FREE:
        delta = mp[MP_DELTA]
        v, d1, d2 = _fsum(coef, 0, t)
        B = seg[3]
        em1 = math.expm1(-delta * s)
        e = 1.0 + em1
        x = seg[1] + mp[MP_P1] * s + (v - seg[4]) + B * em1
        xd = mp[MP_P1] + d1 - delta * B * e
        xdd = d2 + delta * delta * B * e
    elif reg == POS or reg == NEG:
        c = mp[MP_CPOS] if reg == POS else mp[MP_CNEG]
        v, d1, d2 = _fsum(coef, reg, t)
        h, hd, hdd = _hom(s, seg[2], seg[3], mp)
        x = c + v + h
        xd = d1 + hd
        xdd = d2 + hdd
    else:
        c = mp[MP_BETA] if reg == SPOS else -mp[MP_BETA]
        v, d1, d2 = _fsum(coef, reg, t)
        x = c + v
        xd = d1
        xdd = d2
    return _gfun(reg, t, x, xd, xdd, coef, mp, out)


@njit(cache=True, fastmath=False, error_model="numpy")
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
        v, d1, d2 = _fsum(coef, 0, t0)
        seg[4] = v
        delta = mp[MP_DELTA]
        B = (mp[MP_P1] + d1 - v0) / delta
        seg[3] = B
        xdd = d2 + delta * delta * B
    elif reg == POS or reg == NEG:
        _init_seg(reg, t0, x0, v0, seg, coef, mp)
        _, _, d2 = _fsum(coef, reg, t0)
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
    else:
        return _probe(reg, t0, seg, coef, mp, out)
    return _gfun(reg, t0, x0, v0, xdd, coef, mp, out)


@njit(cache=True, fastmath=False, error_model="numpy")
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


@njit(cache=True, fastmath=False, error_model="numpy")
def _hroot(c0, c1, c2, c3, c4, c5, der, u, lo, hi):
    """Root in (lo, hi) of the Hermite polynomial (der = 0) or of its derivative (der = 1).

    The function is assumed negative just after ``lo`` and positive at ``hi`` (one sign change);
    safeguarded Newton from ``u``.  Used only as the first iterate of :func:`_root`, where the
    true closed form takes over, so its accuracy (the interpolation error) never enters a result.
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
        un = u - f / df if df != 0.0 else 0.5 * (lo + hi)
        if not (lo < un < hi):
            un = 0.5 * (lo + hi)
        if abs(un - u) <= 1e-12 or hi - lo <= 1e-12:
            return un
        u = un
    return u


@njit(cache=True, fastmath=False, error_model="numpy")
def _secant(a, b, fa, fb):
    """Secant (regula falsi) point of a bracket, the first Newton iterate of :func:`_root`."""
    den = fb - fa
    if den == 0.0:
        return 0.5 * (a + b)
    return a - fa * (b - a) / den


@njit(cache=True, fastmath=False, error_model="numpy")
def _root(reg, idx, a, b, fa, seg, coef, mp, buf, ta_guess):
    """Root of out[idx] (derivative out[idx+1]) in [a, b]: Newton with bisection safeguard.

    ``fa`` gives the sign of the function at ``a`` (the bracket must have a single sign change);
    ``ta_guess`` is the first iterate if inside (a, b) (else the midpoint).  The
    returned time is within ~4 ulp of the root and on the far side of it (where the function
    has the sign opposite to ``fa``), so that the state there already belongs to the new region.
    Newton iterates are biased by half the time resolution towards the far side, so that from a
    good first iterate (the Hermite estimate of :func:`_crossing`) two evaluations usually suffice.
    On return ``buf`` holds the state at the returned time if ``buf[9]`` equals it.
    """
    sgn = 1.0 if fa < 0.0 else -1.0  # oriented so that f(lo) < 0 < f(hi)
    lo = a
    hi = b
    tol = 4.0 * 2.220446049250313e-16 * max(1.0, abs(b))
    t = 0.5 * (a + b)
    if ta_guess > a and ta_guess < b:
        t = ta_guess
    dx_old = hi - lo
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
            step = max(0.5 * tol, -f / df + 0.5 * tol) if df > 0.0 else tol
            for _k in range(8):
                t = min(hi, t + step)
                _probe(reg, t, seg, coef, mp, buf)
                if sgn * buf[idx] >= 0.0:
                    return t
                step = 2.0 * tol if _k == 0 else 2.0 * step
            return hi
        tn = t - f / df + 0.5 * tol if df != 0.0 else 0.5 * (lo + hi)
        if not (lo < tn < hi) or abs(tn - t) > 0.5 * dx_old:
            tn = 0.5 * (lo + hi)
        dx_old = abs(tn - t)
        t = tn
    return hi


@njit(cache=True, fastmath=False, error_model="numpy")
def _crossing(reg, j, ta, tb, ga, gda, gdda, gb, gdb, gddb, tol, seg, coef, mp, buf, ext):
    """Earliest crossing of event function j from <= 0 to > tol in [ta, tb], with grazing detection.

    The step is short enough that g' changes sign at most once in it.  Cases:

    * g has a minimum inside: a crossing exists iff g(tb) > tol, and it is the only sign change
      after ta (g falls, then rises through zero), so [ta, tb] is a valid bracket;
    * g has a maximum inside and g(tb) > tol: the only sign change is on the rising part;
    * g has a maximum inside and g(tb) <= tol: a graze (crossing and return inside the step) is
      possible; it is ruled out by the concave tangent-line bound or else by locating the
      extremum (root of g') and testing its value;
    * monotonic: a crossing iff g(tb) > tol.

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
        if min(ga + 1.5 * gda * h, gb - 1.5 * gdb * h) < 0.0:
            return np.inf
        c0, c1, c2, c3, c4, c5 = _herm(min(ga, 0.0), gda, gdda, gb, gdb, gddb, h)
        # root of g' (positive before, negative after): the Hermite derivative with flipped sign
        um = _hroot(-c0, -c1, -c2, -c3, -c4, -c5, 1, _secant(0.0, 1.0, -gda, -gdb), 0.0, 1.0)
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
    # a crossing in the step: the only sign change after ta (see above)
    c0, c1, c2, c3, c4, c5 = _herm(min(ga, 0.0), gda, gdda, gb, gdb, gddb, h)
    u0 = 0.5 * _secant(0.0, 1.0, gda, gdb) if maxin else 1.0
    ur = _hroot(c0, c1, c2, c3, c4, c5, 0, u0, 0.0, 1.0)
    return _root(reg, idx, ta, tb, -1.0, seg, coef, mp, buf, ta + ur * h)


@njit(cache=True, fastmath=False, error_model="numpy")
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
    return min(xm, buf[0])


@njit(cache=True, fastmath=False, error_model="numpy")
def _bval(which, t, coef, mp):
    """Boundary b_pos (which=1) or b_neg (which=2) and its derivative at t."""
    if which == 1:
        if mp[MP_HASGP] != 0.0:
            v, d1, _ = _fsum(coef, 5, t)
        else:
            v, d1 = 0.0, 0.0
        return mp[MP_BETA] + v, d1
    if mp[MP_HASGN] != 0.0:
        v, d1, _ = _fsum(coef, 6, t)
    else:
        v, d1 = 0.0, 0.0
    return -mp[MP_BETA] + v, d1


@njit(cache=True, fastmath=False, error_model="numpy")
def _force(which, t, coef, mp):
    """R(t) = f - b'' - delta b' on the positive (which=1) or negative (which=2) flank."""
    v, _, _ = _fsum(coef, 7 if which == 1 else 8, t)
    return mp[MP_MEAN] + v


@njit(cache=True, fastmath=False, error_model="numpy")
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


@njit(cache=True, fastmath=False, error_model="numpy")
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
    work = np.zeros(8 + 4 * 10 + 4 + 2)
    seg = _unmanaged(work[0:8])
    buf = _unmanaged(work[8:18])
    bufa = _unmanaged(work[18:28])
    bufe = _unmanaged(work[28:38])
    st = _unmanaged(work[48:52])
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
    ext = _unmanaged(work[52:54])
    nev = _probe(reg, t, seg, coef, mp, bufa)
    for j in range(nev):
        ga[j] = bufa[3 + 3 * j]
        gda[j] = bufa[4 + 3 * j]
        gdda[j] = bufa[5 + 3 * j]
    xa = bufa[0]
    xda = bufa[1]
    xdda = bufa[2]
    minx = xa
    ta = t
    status = 0
    nsteps = 0
    dt_cap = np.inf  # step cap after a rejected free-flight step (several extrema in it)
    while True:
        nsteps += 1
        dt = dt_free if (reg == FREE or reg == SPOS or reg == SNEG) else dt_con
        if reg == POS and bound_step:
            # rigorous no-crossing step: |g'| <= sum_k w_k |X_k| + sqrt(kappa) |hom| envelope
            m1 = mp[MP_SUMW1] + seg[6] * math.exp(-mp[MP_A] * (ta - seg[0]))
            if m1 > 0.0:
                dtb = -0.9 * ga[0] / m1
                if dtb > dt:
                    dt = min(dtb, dt_free)
        tb = ta + min(dt, dt_cap)
        if tb >= t_next:
            tb = t_next
        if isamp < nsamp and sample_tau[isamp] <= tb:
            tb = sample_tau[isamp]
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
            u_cut = 2.0
            for j in range(nev):
                c0, c1, c2, c3, c4, c5 = _herm(ga[j], gda[j], gdda[j], gb[j], gdb[j], gddb[j], tb - ta)
                nch = 0
                dl = gda[j]
                for k in range(1, 9):
                    u = k / 8.0
                    dr = (
                        gdb[j]
                        if k == 8
                        else (c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))) / (tb - ta)
                    )
                    if (dl < 0.0 and dr > 0.0) or (dl > 0.0 and dr < 0.0):
                        nch += 1
                        if nch == 1:
                            u1 = u
                        elif nch == 2:
                            u_cut = min(u_cut, u1 if u1 < u else 0.5 * u)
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
        for j in range(nev):
            te = _crossing(
                reg, j, ta, tb, ga[j], gda[j], gdda[j], gb[j], gdb[j], gddb[j], tol, seg, coef, mp, bufa, ext
            )
            if te < t_ev:
                t_ev = te
                j_ev = j
                if bufa[9] == te:
                    bufe[:] = bufa[:]  # the root search ended with an evaluation at the event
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
            ul = 0.0
            dl = c1
            for k in range(1, 9):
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
        elif xda < 0.0 and ve > 0.0 and hh > 0.0 and max(xa + 1.5 * xda * hh, xe - 1.5 * ve * hh) <= minx:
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
            ta = t_ev
            continue
        # ---- no event in (ta, tb]: stops
        while isamp < nsamp and sample_tau[isamp] <= tb:
            samp_x[isamp] = xb
            samp_v[isamp] = xdb
            isamp += 1
        if tb >= t_next:
            amp[period] = max(0.0, beta - minx)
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
