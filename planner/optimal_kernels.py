"""Compiled inner loops of the optimal retiming (:mod:`planner.optimal`), and paper mode's
constant curve speed (:func:`planner.curve_speed.curve_speed`: knots, splines, ADLC, check).

The passes step node by node, and a new curve's tables are a few hundred small array
expressions: in plain Python or numpy both are bound by the interpreter's per-operation cost
(microseconds each), not by the arithmetic.  These functions are the same formulas as loops
over scalars, compiled by numba (``cache=True``: the machine code is kept next to this file
after the first compilation).  Without numba they run as plain Python, correctly but slowly.

Every formula is the one documented in :mod:`planner.optimal` (module docstring, ``_Curve``,
``_Tables``) or, for the curve speed, :mod:`planner.curve_speed`; the notation here follows
them.  Arrays are float64; a NaN in a kept-step array
(``fcap``, ``bcap``) means "not computed yet".
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the math usable

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


# error_model="numpy": a division by zero gives inf / nan as numpy does (the formulas rely
# on it), not an exception.
_JIT = {"cache": True, "error_model": "numpy", "nogil": True}


# ---------------------------------------------------------------------- passes
# A pass step over interval k reads one row of 14 floats (planner.optimal._Tables' layout),
# made from the node coefficients when the step is taken (not stored: a new curve's passes
# take each step once, and most later steps start on the cap, whose result is kept).
@njit(**_JIT)
def _row(m: np.ndarray, b: np.ndarray, c: np.ndarray, sing: np.ndarray, h: np.ndarray,
         t0: float, t1: float, k: int, side: int, out: np.ndarray) -> None:
    """Row of interval k with torque limits (t0, t1) into ``out`` (14,): side 0 forward
    (explicit bounds at node k, quadratics at k + 1), side 1 backward (explicit at k + 1,
    quadratics at k).  A wheel with m_i ~ 0 (``sing``) has no sdd bound (T = inf,
    B = C = 0) and no quadratic (A = B = K = 0)."""
    h2 = 2.0 * h[k]
    known = k if side == 0 else k + 1
    other = k + 1 if side == 0 else k
    for w in range(2):
        t = t0 if w == 0 else t1
        mk = m[known, w]
        if sing[known, w]:
            out[3 * w] = math.inf
            out[3 * w + 1] = 0.0
            out[3 * w + 2] = 0.0
        else:
            am = abs(mk)
            inv = 1.0 / am
            sg = 1.0 if mk > 0.0 else (-1.0 if mk < 0.0 else 0.0)
            out[3 * w] = inv * t
            out[3 * w + 1] = sg * b[known, w] * inv
            out[3 * w + 2] = sg * c[known, w] * inv
        mo = m[other, w]
        if sing[other, w]:
            kq, sgb, sgc = 0.0, 0.0, 0.0
        else:
            sg = 1.0 if mo > 0.0 else (-1.0 if mo < 0.0 else 0.0)
            kq, sgb, sgc = abs(mo), sg * b[other, w], sg * c[other, w]
        kh = kq / h2
        if side == 0:
            out[6 + w] = kh + sgb
            out[8 + w] = sgc
        else:
            out[6 + w] = kh - sgb
            out[8 + w] = -sgc
        out[10 + w] = kh
        out[12 + w] = t


@njit(**_JIT)
def table_rows(m: np.ndarray, b: np.ndarray, c: np.ndarray, sing: np.ndarray, h: np.ndarray,
               tau_int: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward and backward rows (the ``_Tables`` layout) of the intervals ``rows``, with
    ``tau_int[i]`` the two torque limits of interval ``rows[i]``: the rows the passes make
    step by step (:func:`_row`), as tables (for inspection and tests)."""
    nr = rows.shape[0]
    F = np.empty((nr, 14))
    B = np.empty((nr, 14))
    for i in range(nr):
        _row(m, b, c, sing, h, tau_int[i, 0], tau_int[i, 1], rows[i], 0, F[i])
        _row(m, b, c, sing, h, tau_int[i, 0], tau_int[i, 1], rows[i], 1, B[i])
    return F, B


@njit(**_JIT)
def _quadratic_bounds(row: np.ndarray, q_known: float, bound: float) -> float:
    """``bound`` lowered by both wheels' quadratics of a row (A z^2 + Bq z - (t + K q) <= 0
    gives z <= 2C / (Bq + sqrt(Bq^2 + 4 A C)) where that root is positive) at the known
    node's q (the same step in both passes)."""
    for w in range(2):
        a, b = row[6 + w], row[8 + w]
        cc = row[12 + w] + row[10 + w] * q_known
        d = b * b + 4.0 * a * cc
        if d >= 0.0:
            r = b + math.sqrt(d)
            if r > 0.0:
                z = 2.0 * cc / r
                if z * z < bound:
                    bound = z * z
    return bound


@njit(**_JIT)
def backward_pass(m: np.ndarray, b: np.ndarray, c: np.ndarray, sing: np.ndarray,
                  h: np.ndarray, tau_int: np.ndarray, q_end: float, cap: np.ndarray,
                  bcap: np.ndarray) -> np.ndarray:
    """Largest q at every node (at most ``cap``) from which q_end at the end is reachable:
    per interval, q_k <= q_{k+1} + 2h D_{k+1}(sd_{k+1}) and the quadratic bound at node k
    (the curve's node coefficients m, b, c (N, 2), its singular mask, h (N-1,) and the
    intervals' torque limits tau_int (N-1, 2)).  A step from the cap is kept in ``bcap``
    (NaN: not yet)."""
    n = cap.shape[0]
    row = np.empty(14)
    qb = np.empty(n)
    qb[n - 1] = min(q_end, cap[n - 1])
    for k in range(n - 2, -1, -1):
        y2 = qb[k + 1]
        on_cap = y2 == cap[k + 1]
        u2 = bcap[k] if on_cap else math.nan
        if math.isnan(u2):
            _row(m, b, c, sing, h, tau_int[k, 0], tau_int[k, 1], k, 1, row)
            y = math.sqrt(y2)
            lo = -row[0] - row[1] * y2 - row[2] * y
            lo1 = -row[3] - row[4] * y2 - row[5] * y
            if lo1 > lo:
                lo = lo1
            u2 = y2 - 2.0 * h[k] * lo
            u2 = _quadratic_bounds(row, y2, u2)
            if on_cap:
                bcap[k] = u2
        if u2 > cap[k]:
            u2 = cap[k]
        qb[k] = u2 if u2 > 0.0 else 0.0
    return qb


@njit(**_JIT)
def forward_pass(m: np.ndarray, b: np.ndarray, c: np.ndarray, sing: np.ndarray,
                 h: np.ndarray, tau_int: np.ndarray, q0: float, qb: np.ndarray,
                 cap: np.ndarray, fcap: np.ndarray) -> np.ndarray:
    """Largest acceleration from q0, capped by the backward limit qb (itself below the caps):
    q_{k+1} <= q_k + 2h U_k(sd_k) and the quadratic bound at node k+1 (the curve as in
    :func:`backward_pass`).  A step from the cap is kept in ``fcap`` (NaN: not yet)."""
    n = qb.shape[0]
    row = np.empty(14)
    q = np.empty(n)
    q[0] = q0
    for k in range(n - 1):
        x2 = q[k]
        on_cap = x2 == cap[k]
        y2 = fcap[k] if on_cap else math.nan
        if math.isnan(y2):
            _row(m, b, c, sing, h, tau_int[k, 0], tau_int[k, 1], k, 0, row)
            u = math.sqrt(x2)
            hi = row[0] - row[1] * x2 - row[2] * u
            hi1 = row[3] - row[4] * x2 - row[5] * u
            if hi1 < hi:
                hi = hi1
            y2 = x2 + 2.0 * h[k] * hi
            y2 = _quadratic_bounds(row, x2, y2)
            if on_cap:
                fcap[k] = y2
        if y2 > qb[k + 1]:
            y2 = qb[k + 1]
        q[k + 1] = y2 if y2 > 0.0 else 0.0
    return q


@njit(**_JIT)
def _first_violation(b: float, c: float, tau: float) -> float:
    """Smallest sd > 0 with |b sd^2 + c sd| = tau (planner.curve_speed.first_violation_speed
    at one point)."""
    cp = abs(c)
    bp = -b if c < 0.0 else b
    tb = 4.0 * tau * bp
    cc = cp * cp
    disc = cc + tb
    if disc >= 0.0:
        return 2.0 * tau / (cp + math.sqrt(disc))
    return (cp + math.sqrt(cc - tb)) / (2.0 * abs(bp))


@njit(**_JIT)
def _first_root(A: float, B: float, C: float) -> float:
    """z <= 2C / (B + sqrt(B^2 + 4AC)) of A z^2 + B z - C <= 0 (C > 0), inf if none."""
    disc = B * B + 4.0 * A * C
    den = B + math.sqrt(max(disc, 0.0))
    if disc >= 0.0 and den > 0.0:
        return 2.0 * C / den
    return math.inf


@njit(**_JIT)
def _zeta_of(x1: float, y1: float, x2: float, y2: float, x3: float, y3: float
             ) -> tuple[float, float, float, float]:
    """zeta' = |f'| [1, kappa], zeta'' = (f'.f''/|f'|) [1, kappa] + |f'| [0, kappa']
    (planner.path.Bezier5.zeta at one point) from the first three derivatives (x, y each)
    there."""
    speed2 = x1 * x1 + y1 * y1
    speed = math.sqrt(speed2)
    c12 = x1 * y2 - y1 * x2
    dot12 = x1 * x2 + y1 * y2
    inv3 = 1.0 / (speed2 * speed)
    kappa = c12 * inv3
    dkappa = ((x1 * y3 - y1 * x3) - 3.0 * c12 * dot12 / speed2) * inv3
    dspeed = dot12 / speed
    return speed, speed * kappa, dspeed, dspeed * kappa + speed * dkappa


@njit(**_JIT)
def _derivative_table(power: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(6, n): the first three derivatives at the points ``u`` from the power basis (row q
    multiplies u**q; columns 2-7: x, y of f', f'', f'''), one column per point, each the sum
    over q = 0..5 in that order.  The loops that then take square roots and divide read this
    table: one point's chain of them is long, and the processor overlaps the chains of
    consecutive points only when an iteration holds little else (the same operations as one
    loop doing both, about twice as fast); and the sums are made for all points at once, in
    loops over the points that the compiler runs several points at a time."""
    n = u.shape[0]
    der = np.zeros((6, n))
    uq = np.ones(n)
    for q in range(6):
        for d in range(6):
            coef = power[q, d + 2]
            row = der[d]
            for i in range(n):
                row[i] += uq[i] * coef
        for i in range(n):
            uq[i] *= u[i]
    return der


@njit(**_JIT)
def curve_terms(power: np.ndarray, s: np.ndarray, f: int, consts: np.ndarray,
                tau: np.ndarray, mvc_margin: float, singular_rtol: float, buf: np.ndarray):
    """Everything :class:`planner.optimal._Curve` holds for the nodes ``s`` of a Bezier curve
    with power-basis matrix ``power`` (6, 8) (f, f', f'', f''' side by side), ``f``
    sub-samples per interval; ``consts`` = J^-1 (4, row-major), M (4), k, fv (2),
    qd_max^2 (2); written into the curve entry ``buf`` (:func:`entry_views`, all but its
    pass data): s, h, the caps (N,) (speed chords, the non-singular torque MVC, the sdd = 0
    limit where m_i changes sign; the caller adds the singular MVC when ``any_singular``),
    the node coefficients (N, 2) and the coefficients at the (N-1) f + 1 sub-samples
    ((N-1) f + 1, 2: sub-sample j of interval k is row k f + j, node k row k f).

    Returns (sing, scale0, scale1, sd_kin, sd_boundary, sd_dyn, any_singular): the (N, 2)
    mask of zero effective inertia and the pieces of the constant curve speed.
    """
    n = s.shape[0]
    n1 = n - 1
    P = n1 * f + 1
    s_v, h, cap, m, b, c, mf, bf, cf, _ = entry_views(buf, n, f)
    s_v[:] = s
    j00, j01, j10, j11 = consts[0], consts[1], consts[2], consts[3]
    m00, m01, m10, m11 = consts[4], consts[5], consts[6], consts[7]
    kc = consts[8]
    fv0, fv1 = consts[9], consts[10]
    qd20, qd21 = consts[11], consts[12]
    for k in range(n1):
        h[k] = s[k + 1] - s[k]
    frac = _fractions(f)
    at = np.empty(P)  # the sub-samples
    for p in range(P - 1):
        k = p // f
        at[p] = s[k] + h[k] * frac[p - k * f]
    at[P - 1] = 1.0
    der = _derivative_table(power, at)
    qs = np.empty(P)
    scale0 = 0.0
    scale1 = 0.0
    for p in range(P):
        z10, z11, z20, z21 = _zeta_of(der[0, p], der[1, p], der[2, p], der[3, p],
                                      der[4, p], der[5, p])
        if p == 0:
            scale0 = z10
        if p == P - 1:
            scale1 = z10
        w0 = j00 * z10 + j01 * z11  # w = J^-1 zeta'
        w1 = j10 * z10 + j11 * z11
        v0 = j00 * z20 + j01 * z21  # J^-1 zeta''
        v1 = j10 * z20 + j11 * z21
        diff = w0 - w1
        mf[p, 0] = m00 * w0 + m01 * w1
        mf[p, 1] = m10 * w0 + m11 * w1
        bf[p, 0] = m00 * v0 + m01 * v1 + kc * (w1 * diff)
        bf[p, 1] = m10 * v0 + m11 * v1 + kc * (-w0 * diff)
        cf[p, 0] = fv0 * w0
        cf[p, 1] = fv1 * w1
        qa = qd20 / max(w0 * w0, 1e-300)
        qb_ = qd21 / max(w1 * w1, 1e-300)
        qs[p] = min(qa, qb_)
    # Speed cap: q is linear between the nodes, the limit X(s) = (qd_max / |w(s)|)^2 is not.
    # The chord through (X_k, X_{k+1}) exceeds X by at most `viol` at the sub-samples (plus
    # the second-difference allowance between them).  Two admissible node pairs per
    # interval: that chord lowered by `viol`, or a flat chord at the interval's minimum
    # (where X changes a lot in one interval, e.g. where a sharp corner leaves its line):
    # the one with the larger sum, unless the chord pair would push a node below half the
    # flat one.
    d2 = np.zeros(P)
    for p in range(1, P - 1):
        d2[p] = abs(qs[p - 1] - 2.0 * qs[p] + qs[p + 1])
    c0 = np.empty(n1)
    c1 = np.empty(n1)
    for k in range(n1):
        lo = qs[k * f]
        hi = qs[k * f + f]
        viol = -math.inf
        flat = math.inf
        for j in range(f + 1):
            win = qs[k * f + j]
            allow = 0.25 * d2[k * f + j]
            chord = lo + (hi - lo) * frac[j]
            viol = max(viol, chord - win + allow)
            flat = min(flat, win - allow)
        viol += 1e-9 * lo
        flat *= 1.0 - 1e-9
        a0 = lo - viol
        a1 = hi - viol
        if (2.0 * flat > a0 + a1) or (min(a0, a1) < 0.5 * flat):
            a0 = flat
            a1 = flat
        c0[k] = a0
        c1[k] = a1
    cap_speed = np.empty(n)
    for k in range(n1):
        cap_speed[k] = c0[k]
    cap_speed[n - 1] = c1[n1 - 1]
    for k in range(1, n - 1):
        cap_speed[k] = min(cap_speed[k], c1[k - 1])
    # Node coefficients, the singular mask and the torque MVC (non-singular criterion).
    am_max = 0.0
    for k in range(n):
        for w in range(2):
            m[k, w] = mf[k * f, w]
            b[k, w] = bf[k * f, w]
            c[k, w] = cf[k * f, w]
            am_max = max(am_max, abs(m[k, w]))
    sing = np.empty((n, 2), dtype=np.bool_)
    any_singular = False
    for k in range(n):
        for w in range(2):
            sing[k, w] = abs(m[k, w]) <= singular_rtol * am_max
            any_singular = any_singular or sing[k, w]
    for k in range(n):
        A = b[k, 0] * m[k, 1] - b[k, 1] * m[k, 0]
        Bq = c[k, 0] * m[k, 1] - c[k, 1] * m[k, 0]
        K = tau[0] * abs(m[k, 1]) + tau[1] * abs(m[k, 0])
        r = min(_first_root(A, Bq, K), _first_root(-A, -Bq, K))
        cap_tq = ((1.0 - mvc_margin) * r) ** 2
        cap[k] = min(cap_speed[k], cap_tq)
    # The sdd = 0 limit at the sub-samples.
    sd_dyn = math.inf
    fv_first = math.inf
    fv_last = math.inf
    for p in range(P):
        lim = min(_first_violation(bf[p, 0], cf[p, 0], tau[0]),
                  _first_violation(bf[p, 1], cf[p, 1], tau[1]))
        sd_dyn = min(sd_dyn, lim)
        if p == 0:
            fv_first = lim
        if p == P - 1:
            fv_last = lim
    # Where a wheel's m_i(s) changes sign inside an interval, a constant sdd cannot meet the
    # torque bounds of both nodes above that wheel's sdd = 0 limit (at m_i = 0 it binds
    # whatever sdd is: there the MVC is that limit); the node MVC misses it.  Both nodes are
    # capped there up front (rather than left for a repair round to find).
    for k in range(n1):
        for w in range(2):
            if m[k, w] * m[k + 1, w] < 0.0:
                lim = math.inf
                for j in range(f + 1):
                    lim = min(lim, _first_violation(bf[k * f + j, w], cf[k * f + j, w], tau[w]))
                lim = ((1.0 - mvc_margin) * lim) ** 2
                cap[k] = min(cap[k], lim)
                cap[k + 1] = min(cap[k + 1], lim)
    sd_kin = math.inf
    for k in range(n):
        sd_kin = min(sd_kin, cap_speed[k])
    sd_kin = math.sqrt(sd_kin)
    sd_boundary = min(fv_first, fv_last)
    return sing, scale0, scale1, sd_kin, sd_boundary, sd_dyn, any_singular


# ---------------------------------------------------------------------- the check
@njit(**_JIT)
def _fractions(f: int) -> np.ndarray:
    """j / f for j = 0..f (the sub-samples' places in their interval: divided once, not at
    every sub-sample)."""
    out = np.empty(f + 1)
    for j in range(f + 1):
        out[j] = j / f
    return out


@njit(**_JIT)
def torque_ratio(q: np.ndarray, h: np.ndarray, sub_m: np.ndarray, sub_b: np.ndarray,
                 sub_c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Per interval and wheel, max |tau_i| / tau_i over its sub-samples (both ends included;
    q linear in s, sdd constant; the coefficients as curve_terms gives them), shape
    (N-1, 2)."""
    n1 = h.shape[0]
    f = (sub_m.shape[0] - 1) // n1
    f1 = f + 1
    out = np.zeros((n1, 2))
    frac = _fractions(f)
    for k in range(n1):
        dq = q[k + 1] - q[k]
        a = dq / (h[k] + h[k])
        for j in range(f1):
            qq = frac[j] * dq + q[k]
            if qq < 0.0:
                qq = 0.0
            sq = math.sqrt(qq)
            for w in range(2):
                p = k * f + j
                t = abs(sub_m[p, w] * a + sub_b[p, w] * qq + sub_c[p, w] * sq)
                if t > out[k, w]:
                    out[k, w] = t
    for k in range(n1):
        out[k, 0] /= tau[0]
        out[k, 1] /= tau[1]
    return out


# ---------------------------------------------------------------------- profiles
@njit(**_JIT)
def _interp(x: float, xp: np.ndarray, fp: np.ndarray, left: float, right: float) -> float:
    """np.interp at one point (xp increasing)."""
    n = xp.shape[0]
    if x > xp[n - 1]:
        return right
    if x < xp[0]:
        return left
    if x == xp[n - 1]:
        return fp[n - 1]
    lo, hi = 0, n - 1  # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    return _between(x, xp, fp, lo, hi)


@njit(**_JIT)
def _between(x: float, xp: np.ndarray, fp: np.ndarray, lo: int, hi: int) -> float:
    """np.interp's value at x in the interval xp[lo] <= x < xp[hi]."""
    slope = (fp[hi] - fp[lo]) / (xp[hi] - xp[lo])
    out = slope * (x - xp[lo]) + fp[lo]
    if math.isnan(out):
        out = slope * (x - xp[hi]) + fp[hi]
        if math.isnan(out) and fp[lo] == fp[hi]:
            out = fp[lo]
    return out


@njit(**_JIT)
def _interp_steps(step: float, xp: np.ndarray, fp: np.ndarray, out: np.ndarray) -> None:
    """out[j] = :func:`_interp` (j step, xp, fp, fp[0], fp[-1]) for every j, ``xp``
    non-decreasing: the points rise, so one walk along xp finds each one's interval (the
    last xp[lo] <= x, as _interp's bisection does, and its value there: :func:`_between`)."""
    m = xp.shape[0]
    lo = 0
    for j in range(out.shape[0]):
        x = j * step
        if x >= xp[m - 1]:
            out[j] = fp[m - 1]
            continue
        if x < xp[0]:
            out[j] = fp[0]
            continue
        while xp[lo + 1] <= x:
            lo += 1
        out[j] = _between(x, xp, fp, lo, lo + 1)


@njit(**_JIT)
def grid_profile(s: np.ndarray, q: np.ndarray):
    """Phases of a profile with q = sd^2 linear in s between the nodes: (status, buf), the P
    phases in one array (one array to hand back to Python, not four: planner.optimal._phases
    takes the views) ``buf`` = [t (P+1) | s (P) | sd (P) | sdd (P)], t the phase boundaries
    and s, sd, sdd at each phase start.  Nodes closer than 1e-14 to the next are dropped;
    status 1: one node left (buf = [0, s, sd, 0]), 2: the profile stalls (sd = 0 at both
    ends of an interval)."""
    n = s.shape[0]
    keep = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if i == n - 1 or s[i + 1] - s[i] > 1e-14:
            keep[m] = i
            m += 1
    ss = np.empty(m)
    sd = np.empty(m)
    qq = np.empty(m)
    for i in range(m):
        ss[i] = s[keep[i]]
        qq[i] = max(q[keep[i]], 0.0)
        sd[i] = math.sqrt(qq[i])
    if m < 2:
        out = np.zeros(4)
        out[1] = ss[0]
        out[2] = sd[0]
        return 1, out
    p = m - 1
    out = np.empty(4 * p + 1)
    out[0] = 0.0
    for k in range(p):
        vsum = sd[k] + sd[k + 1]
        if vsum <= 0.0:
            return 2, out
        h2 = (ss[k + 1] - ss[k]) + (ss[k + 1] - ss[k])
        out[k + 1] = out[k] + h2 / vsum
        out[3 * p + 1 + k] = (qq[k + 1] - qq[k]) / h2
        out[p + 1 + k] = ss[k]
        out[2 * p + 1 + k] = sd[k]
    return 0, out


@njit(**_JIT)
def _search(a: np.ndarray, v: float, right: bool) -> int:
    """np.searchsorted(a, v, side) by bisection (the same answer on a sorted ``a``)."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= v if right else a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def _leading(s: np.ndarray, q: np.ndarray, so: np.ndarray, qo: np.ndarray,
             q_before: float, q_after: float, above: bool) -> int:
    """How many of the nodes (s, q), from the first, lie on or below the other ramp (so, qo)
    (``above``: strictly above it), the other ramp interpolated linearly (q_before / q_after
    outside it).  The two ramps of a line cross once, so d_i = q_i - the other ramp
    at s_i changes sign once and the nodes on one side are a prefix: the answer is
    np.searchsorted(d, 0, "right") (``above``: np.searchsorted(-d, 0, "left")), found by
    bisection with d evaluated at the probed nodes only (the same probes, so the same
    answer, as over the whole array: O(log n) interpolations, not n)."""
    lo, hi = 0, s.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        d = q[mid] - _interp(s[mid], so, qo, q_before, q_after)
        if (d > 0.0) if above else (d <= 0.0):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**_JIT)
def line_profile(sa: np.ndarray, qa: np.ndarray, brake_dist: np.ndarray, brake_q: np.ndarray,
                 length: float, qtop: float, q0: float, tol: float):
    """min(acceleration ramp (sa, qa) from q0, top speed, braking ramp) over [0, length] in
    the segment's own s = x / length (planner.optimal._const_profile): grid_profile's
    result, or status 3 when q0 is above the braking limit."""
    L = length
    nb = brake_dist.shape[0]
    sb = np.empty(nb)
    qb = np.empty(nb)
    for i in range(nb):
        sb[i] = L - brake_dist[nb - 1 - i]
        qb[i] = brake_q[nb - 1 - i]
    na = sa.shape[0]
    if sa[na - 1] <= sb[0]:  # both ramps reach the top speed: cruise in between
        skip = 1 if sa[na - 1] == sb[0] else 0
        n = na + nb - skip
        s = np.empty(n)
        q = np.empty(n)
        s[:na] = sa
        q[:na] = qa
        s[na:] = sb[skip:]
        q[na:] = qb[skip:]
    else:
        ia = _leading(sa, qa, sb, qb, qtop, qb[nb - 1], False)  # acceleration nodes on it
        if ia == 0:
            if q0 > _interp(sa[0], sb, qb, qtop, qb[nb - 1]) * (1.0 + tol) + 1e-300:
                return 3, np.zeros(4)
            ia = 1
        jb = _leading(sb, qb, sa, qa, qa[0], qtop, True)  # its first braking node
        if jb >= nb:  # the acceleration ends below the braking ramp: end on it at L
            m = 0
            for i in range(na):
                if sa[i] < L:
                    m += 1
            s = np.empty(m + 1)
            q = np.empty(m + 1)
            j = 0
            for i in range(na):
                if sa[i] < L:
                    s[j] = sa[i]
                    q[j] = qa[i]
                    j += 1
            s[m] = L
            q[m] = _interp(L, sa, qa, qa[0], qtop)
        else:
            # crossing of the acceleration piece after node ia-1 and the braking piece
            # before jb
            s1, q1 = sa[ia - 1], qa[ia - 1]
            ka = (qa[ia] - q1) / (sa[ia] - s1) if ia < na else 0.0
            if jb == 0:
                kb, s2, q2 = 0.0, sb[0], qtop
            else:
                s2, q2 = sb[jb - 1], qb[jb - 1]
                kb = (qb[jb] - q2) / (sb[jb] - s2)
            den = ka - kb
            s_star = (q2 - q1 + ka * s1 - kb * s2) / den if den > 0.0 else s1
            s_star = min(max(s_star, s1), sb[jb])
            q_star = q1 + ka * (s_star - s1)
            n = ia + 1 + nb - jb
            s = np.empty(n)
            q = np.empty(n)
            s[:ia] = sa[:ia]
            q[:ia] = qa[:ia]
            s[ia] = s_star
            q[ia] = q_star
            s[ia + 1:] = sb[jb:]
            q[ia + 1:] = qb[jb:]
    L2 = L * L
    for i in range(s.shape[0]):
        s[i] /= L
        q[i] /= L2
    return grid_profile(s, q)


# ---------------------------------------------------------------------- lines in one call
# A line or rotation (planner.optimal._ConstSeg) reaches these as its staircases from rest
# (v, g, q, dist of planner.optimal._Stairs) and ``k`` = (m0, m1, b0, b1, c0, c1, tau0,
# tau1), its unit coefficients and torque limits.
@njit(**_JIT)
def _rate(k: np.ndarray, v: float, accel: bool) -> float:
    """U(v) (accel) or D(v) (braking magnitude) at one speed (planner.optimal._rates)."""
    out = math.inf
    for w in range(2):
        m, b, c, tau = k[w], k[2 + w], k[4 + w], k[6 + w]
        p = math.copysign(b * v * v + c * v, m)
        r = ((tau - p) if accel else (tau + p)) / abs(m)
        if r < out:
            out = r
    return out


@njit(**_JIT)
def _ramp(v: np.ndarray, g: np.ndarray, q: np.ndarray, dist: np.ndarray, k: np.ndarray,
          top: float, v_lo: float, accel: bool) -> tuple[np.ndarray, np.ndarray]:
    """(dist, q) of the staircase from v_lo up to the top speed, cut from the one from rest
    (planner.optimal._ramp: the cut phase at the least rate over [v_lo, v_j])."""
    j = _search(v, v_lo, True)
    if j >= v.shape[0] or v_lo >= top * (1.0 - 1e-12):
        return np.zeros(1), np.full(1, top * top)
    if v_lo <= 0.0:
        return dist, q
    q_lo = v_lo * v_lo
    first = min(_rate(k, v_lo, accel), g[j])
    d_j = (q[j] - q_lo) / (2.0 * first)
    n = v.shape[0] - j + 1
    out_d = np.empty(n)
    out_q = np.empty(n)
    out_d[0] = 0.0
    out_q[0] = q_lo
    shift = d_j - dist[j]
    for i in range(1, n):
        out_d[i] = dist[j + i - 1] + shift
        out_q[i] = q[j + i - 1]
    return out_d, out_q


@njit(**_JIT)
def line_brake(down: np.ndarray, k: np.ndarray, top: float, length: float, v_b: float
               ) -> float:
    """The braking limit at a line's start when its end is limited to v_b: the braking
    staircase ``down`` (rows v, g, q, dist: planner.optimal._Stairs.rows) from
    min(v_b, top) read at the line's length (the top speed beyond it)."""
    bd, bq = _ramp(down[0], down[1], down[2], down[3], k, top, min(v_b, top), False)
    return math.sqrt(_interp(length, bd, bq, bq[0], top * top))


@njit(**_JIT)
def const_profile(up: np.ndarray, down: np.ndarray, k: np.ndarray, top: float, length: float,
                  v0: float, v_b: float, tol: float):
    """A line's or rotation's profile from v0 with its end limited to v_b
    (planner.optimal._const_profile with the braking ramp from min(v_b, top); the
    staircases ``up``, ``down`` as in :func:`line_brake`): line_profile's result and sd at
    its end (the profile's last phase run to its end)."""
    qtop = top * top
    bd, bq = _ramp(down[0], down[1], down[2], down[3], k, top, min(v_b, top), False)
    q0 = min(v0 * v0, qtop)
    ad, aq = _ramp(up[0], up[1], up[2], up[3], k, top, math.sqrt(q0), True)
    status, buf = line_profile(ad, aq, bd, bq, length, qtop, q0, tol)
    if status == 0:
        p = (buf.shape[0] - 1) // 4  # (grid_profile's layout: the last phase's t, sd, sdd)
        tau = buf[p] - buf[p - 1]
        sd_end = buf[3 * p] + buf[4 * p] * tau + 0.5 * 0.0 * tau * tau
    elif status == 1:  # (one node: its speed)
        sd_end = buf[2]
    else:  # (no profile: the caller raises)
        sd_end = 0.0
    return status, buf, sd_end


# ---------------------------------------------------------------------- curves in one call
@njit(**_JIT)
def curve_forward(buf: np.ndarray, n: int, f: int, sing: np.ndarray, block: np.ndarray,
                  q0: float, qb: np.ndarray, cap: np.ndarray, tau: np.ndarray):
    """:func:`forward_pass` of the curve entry ``buf`` (N = ``n`` nodes, ``f`` sub-samples
    per interval: :func:`entry_views`) with the pass data ``block`` and caps ``cap``,
    :func:`grid_profile` of its node values and :func:`torque_ratio` of them (against
    ``tau``), in one call: (status, the largest ratio, out), ``out`` = [q (N) | ratio (N-1,
    2) row by row | grid_profile's array]."""
    s, h, _, m, b, c, sub_m, sub_b, sub_c, _ = entry_views(buf, n, f)
    tau_int, fcap, _ = block_views(block, n - 1)
    q = forward_pass(m, b, c, sing, h, tau_int, q0, qb, cap, fcap)
    status, prof = grid_profile(s, q)
    ratio = torque_ratio(q, h, sub_m, sub_b, sub_c, tau)
    out = np.empty(3 * n - 2 + prof.shape[0])
    out[:n] = q
    worst = -math.inf
    for i in range(n - 1):
        for w in range(2):
            r = ratio[i, w]
            out[n + 2 * i + w] = r
            if r > worst or math.isnan(r):
                worst = r
    out[3 * n - 2:] = prof
    return status, worst, out


@njit(**_JIT)
def curve_backward(buf: np.ndarray, n: int, f: int, sing: np.ndarray, block: np.ndarray,
                   q_end: float, cap: np.ndarray) -> np.ndarray:
    """:func:`backward_pass` of the curve entry ``buf`` (as :func:`curve_forward`)."""
    _, h, _, m, b, c, _, _, _, _ = entry_views(buf, n, f)
    tau_int, _, bcap = block_views(block, n - 1)
    return backward_pass(m, b, c, sing, h, tau_int, q_end, cap, bcap)


@njit(**_JIT)
def _entry_size(n: int, f: int) -> int:
    """Length of a curve entry's array (:func:`entry_views`)."""
    n1 = n - 1
    return 2 * n + n1 + 6 * n + 6 * (n1 * f + 1) + 4 * n1


@njit(**_JIT)
def entry_views(buf: np.ndarray, n: int, f: int):
    """The pieces of a curve entry's array (:func:`curve_entry` lays them end to end) for N
    = ``n`` nodes and ``f`` sub-samples per interval: s, h, cap (N, N-1, N), m, b, c (N, 2),
    sub_m, sub_b, sub_c ((N-1) f + 1, 2) and the pass data ``block`` (4 (N-1),:
    :func:`block_views`), all views of ``buf``."""
    n1 = n - 1
    p = n1 * f + 1
    s = buf[0:n]
    h = buf[n:n + n1]
    cap = buf[n + n1:2 * n + n1]
    i = 2 * n + n1
    m, b, c = _rows(buf, i, n), _rows(buf, i + 2 * n, n), _rows(buf, i + 4 * n, n)
    i += 6 * n
    sub_m, sub_b, sub_c = _rows(buf, i, p), _rows(buf, i + 2 * p, p), _rows(buf, i + 4 * p, p)
    i += 6 * p
    return s, h, cap, m, b, c, sub_m, sub_b, sub_c, buf[i:i + 4 * n1]


@njit(**_JIT)
def _rows(buf: np.ndarray, i: int, rows: int) -> np.ndarray:
    """(rows, 2) from index i of ``buf``, a view."""
    return buf[i:i + 2 * rows].reshape((rows, 2))


@njit(**_JIT)
def block_views(block: np.ndarray, n1: int):
    """A curve's pass data ``block`` = [tau_int (N-1, 2) row by row | fcap (N-1) | bcap
    (N-1)] as those three views (planner.optimal._Tables)."""
    return block[:2 * n1].reshape((n1, 2)), block[2 * n1:3 * n1], block[3 * n1:4 * n1]


# ---------------------------------------------------------------------- curve grid
@njit(**_JIT)
def curve_grid(power: np.ndarray, u: np.ndarray, n: int, weight: float,
               end_splits: int) -> np.ndarray:
    """Nodes in s of a curve (planner.optimal._curve_grid): density 1 - w + (w/2) |kappa| /
    mean |kappa| + (w/2) |kappa'| / mean |kappa'| sampled at ``u``, ``n`` nodes at equal
    shares of its integral, then the first and last ``end_splits`` intervals halved."""
    nu = u.shape[0]
    kap = np.empty(nu)
    dkap = np.empty(nu)
    der = _derivative_table(power, u)
    for i in range(nu):
        x1, y1, x2, y2, x3, y3 = der[0, i], der[1, i], der[2, i], der[3, i], der[4, i], der[5, i]
        speed2 = x1 * x1 + y1 * y1
        inv3 = 1.0 / (speed2 * math.sqrt(speed2))
        c12 = x1 * y2 - y1 * x2
        kap[i] = abs(c12 * inv3)
        dkap[i] = abs(((x1 * y3 - y1 * x3) - 3.0 * c12 * (x1 * x2 + y1 * y2) / speed2) * inv3)
    ak = 0.5 * weight / max(kap.sum() / nu, 1e-12)
    ad = 0.5 * weight / max(dkap.sum() / nu, 1e-12)
    dens = (1.0 - weight) + ak * kap + ad * dkap
    cum = np.empty(nu)
    cum[0] = 0.0
    for i in range(nu - 1):
        cum[i + 1] = cum[i] + (dens[i + 1] + dens[i])
    s = np.empty(n)
    _interp_steps(cum[nu - 1] / (n - 1), cum, u, s)
    s[0] = 0.0
    s[n - 1] = 1.0
    k = min(end_splits, (n - 1) // 2)
    if k <= 0:
        return s
    out = np.empty(n + 2 * k)
    pos = 0
    for j in range(n):
        out[pos] = s[j]
        pos += 1
        if j < k or n - k - 1 <= j < n - 1:  # halve the interval after node j
            out[pos] = 0.5 * (s[j] + s[j + 1])
            pos += 1
    return out


# ---------------------------------------------------------------------- a curve's shape
# [m] a curve's cache key is its shape on this grid: the same corner met again by a replan
# (from a start a little further along the same line) has the same key despite rounding
SHAPE_QUANTUM = 1e-12


@njit(**_JIT)
def shape_key(cp: np.ndarray) -> np.ndarray:
    """The control polygon ``cp`` (6, 2) moved to start at the origin along +x (x, y per
    point, (12,)), on the grid of SHAPE_QUANTUM: a rigid-motion invariant of the curve whose
    bytes are its cache key (planner.optimal.RetimeCache.curve; no -0.0).  Compiled inside
    its callers: :func:`curve_shape` and the fold's planner.fold_kernels.corner_at."""
    x0, y0 = cp[0, 0], cp[0, 1]
    ang = math.atan2(cp[1, 1] - y0, cp[1, 0] - x0)
    ca, sa = math.cos(ang), math.sin(ang)
    out = np.empty(12)
    for i in range(6):
        dx, dy = cp[i, 0] - x0, cp[i, 1] - y0
        out[2 * i] = (np.rint((ca * dx + sa * dy) / SHAPE_QUANTUM) + 0.0) * SHAPE_QUANTUM
        out[2 * i + 1] = (np.rint((ca * dy - sa * dx) / SHAPE_QUANTUM) + 0.0) * SHAPE_QUANTUM
    return out


@njit(**_JIT)
def curve_shape(cp: np.ndarray) -> np.ndarray:
    """:func:`shape_key` of a curve's (read-only) control points, from Python."""
    return shape_key(cp)


# ---------------------------------------------------------------------- a new curve at once
@njit(**_JIT)
def power_basis(cp: np.ndarray, d5: np.ndarray) -> np.ndarray:
    """(6, 8) power-basis matrix of a Bezier curve with control points ``cp`` (6, 2):
    column pairs (x, y) of f, f', f'', f''' (as planner.path.Bezier5.power_basis, d5 its
    (24, 6) derivative rows)."""
    out = np.empty((6, 8))
    for d in range(4):
        for q in range(6):
            for xy in range(2):
                acc = 0.0
                for j in range(6):
                    acc += d5[6 * d + q, j] * cp[j, xy]
                out[q, 2 * d + xy] = acc
    return out


@njit(**_JIT)
def curve_entry(cp: np.ndarray, d5: np.ndarray, u: np.ndarray, nodes: int, weight: float,
                end_splits: int, f: int, consts: np.ndarray, tau: np.ndarray,
                mvc_margin: float, singular_rtol: float):
    """A new curve in one call (its power basis, :func:`curve_grid`, :func:`curve_terms`):
    a new corner of optimal mode pays one call and a few arrays handed back.  Returns (buf,
    sing, cap, block, the least and largest cap, scale0, scale1, sd_kin, sd_boundary, sd_dyn,
    any_singular): curve_terms' arrays, the intervals' torque limits (every one at ``tau``:
    the passes' tau_int) and their kept steps (NaN: none yet) laid end to end in ``buf``
    (:func:`entry_views`), and its views ``cap`` and ``block`` (the pass data)."""
    power = power_basis(cp, d5)
    s = curve_grid(power, u, nodes, weight, end_splits)
    n = s.shape[0]
    n1 = n - 1
    buf = np.empty(_entry_size(n, f))
    sing, scale0, scale1, sd_kin, sd_boundary, sd_dyn, any_singular = curve_terms(
        power, s, f, consts, tau, mvc_margin, singular_rtol, buf)
    _, _, cap, _, _, _, _, _, _, block = entry_views(buf, n, f)
    for k in range(n1):
        block[2 * k] = tau[0]
        block[2 * k + 1] = tau[1]
    block[2 * n1:] = np.nan
    lo = math.inf
    hi = -math.inf
    for k in range(cap.shape[0]):
        lo = min(lo, cap[k])
        hi = max(hi, cap[k])
    return (buf, sing, cap, block, lo, hi, scale0, scale1, sd_kin, sd_boundary, sd_dyn,
            any_singular)


# ---------------------------------------------------------------------- paper mode's curve speed
# planner.curve_speed (Section IV-B, eq. 24, Algorithm 1 steps 6-7): a new corner's knots,
# splines, ADLC and check in one call.  Each piece below is named after the step it does.
_DENSE_POINTS = 129  # the check's grid on s in [0, 1], its ends included
_ZOOM_POINTS = 33  # each zoom grid around a dense-grid minimum


@njit(**_JIT)
def _limits_at(power: np.ndarray, u: np.ndarray, consts: np.ndarray, out: np.ndarray) -> None:
    """Row i of ``out`` (n, 7): (sd_max of eq. 20, the largest constant sd of eq. 24, b_1,
    b_2, c_1, c_2, kappa) at u[i]; ``consts`` = (R, L, M11, M12, k, fv_1, fv_2, qd_max_1,
    qd_max_2, tau_max_1, tau_max_2)."""
    der = _derivative_table(power, u)
    for i in range(u.shape[0]):
        _point_limits(_zeta_of(der[0, i], der[1, i], der[2, i], der[3, i], der[4, i],
                               der[5, i]), consts, out, i)


@njit(**_JIT)
def _point_limits(zeta: tuple[float, float, float, float], consts: np.ndarray,
                  out: np.ndarray, i: int) -> None:
    """Row i of :func:`_limits_at`'s ``out`` from zeta' and zeta'' there.  Eq. 19 written
    out per wheel:
        w = J^-1 zeta',  b = M J^-1 zeta'' + k [w2 (w1 - w2), -w1 (w1 - w2)],  c = fv w."""
    R, L, m11, m12, kc = consts[0], consts[1], consts[2], consts[3], consts[4]
    z10, z11, z20, z21 = zeta
    lo1 = L * z11
    w1 = (z10 + lo1) / R
    w2 = (z10 - lo1) / R
    lo2 = L * z21
    a1 = (z20 + lo2) / R
    a2 = (z20 - lo2) / R
    dw = w1 - w2
    b0 = m11 * a1 + m12 * a2 + kc * w2 * dw
    b1 = m12 * a1 + m11 * a2 - kc * w1 * dw
    c0 = consts[5] * w1
    c1 = consts[6] * w2
    out[i, 0] = min(consts[7] / abs(w1), consts[8] / abs(w2))
    out[i, 1] = min(_first_violation(b0, c0, consts[9]), _first_violation(b1, c1, consts[10]))
    out[i, 2] = b0
    out[i, 3] = b1
    out[i, 4] = c0
    out[i, 5] = c1
    out[i, 6] = z11 / z10


@njit(**_JIT)
def _knot_step(kappa: float, rule: np.ndarray) -> float:
    """Fig. 8: ds = ds_min + (ds_max - ds_min) (1 - u)^2, u = (|kappa| - kappa_min) /
    (kappa_max - kappa_min) clipped to [0, 1]; ``rule`` = (ds_max, ds_min, kappa_min,
    kappa_max) (planner.spline.KnotRule)."""
    u = (kappa - rule[2]) / (rule[3] - rule[2])
    # (a NaN curvature, where |f'| = 0 on a degenerate curve, steps as a straight piece:
    # the march stays finite and inside its grid)
    u = 0.0 if not u > 0.0 else min(u, 1.0)
    return rule[1] + (rule[0] - rule[1]) * (1.0 - u) * (1.0 - u)


@njit(**_JIT)
def _knots(kap: np.ndarray, rule: np.ndarray) -> np.ndarray:
    """Step 1, Fig. 7: s_h = s_{h-1} + ds from 0 to 1, ds from |kappa| at s_{h-1}
    (interpolated on the uniform grid ``kap``) and, so that a step does not jump over a
    curvature peak, no larger than the step the largest grid |kappa| inside it asks for."""
    n = kap.shape[0] - 1
    out = np.empty(int(math.ceil(1.0 / rule[1])) + 2)
    out[0] = 0.0
    count = 1
    s = 0.0
    while True:
        i = min(int(s * n), n - 1)
        ds = _knot_step(kap[i] + (kap[i + 1] - kap[i]) * (s * n - i), rule)
        j = min(int((s + ds) * n) + 1, n)
        top = kap[i]
        for q in range(i + 1, j + 1):
            if kap[q] > top or math.isnan(top):
                top = kap[q]
        ds = min(ds, _knot_step(top, rule))
        s += ds
        if s >= 1.0 - 0.5 * rule[1]:
            break
        out[count] = s
        count += 1
    out[count] = 1.0
    return out[:count + 1]


@njit(**_JIT)
def _natural_spline(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Natural cubic spline through (x_j, y_j) (n, k), k columns at once: (B, C, D) (n-1, k)
    of S(t) = y_j + B_j t + C_j t^2 + D_j t^3 on [x_j, x_{j+1}], t = x - x_j.  The second
    derivatives m_j (m_0 = m_{n-1} = 0) solve the tridiagonal system
        h_{j-1} m_{j-1} + 2 (h_{j-1} + h_j) m_j + h_j m_{j+1} = 6 (dy_j - dy_{j-1}),
    dy_j = (y_{j+1} - y_j) / h_j, by elimination (diagonally dominant: no pivoting); then
    B = dy - h (2 m_j + m_{j+1}) / 6,  C = m_j / 2,  D = (m_{j+1} - m_j) / (6 h)."""
    n, k = y.shape
    h = np.empty(n - 1)
    dy = np.empty((n - 1, k))
    for j in range(n - 1):
        h[j] = x[j + 1] - x[j]
        for c in range(k):
            dy[j, c] = (y[j + 1, c] - y[j, c]) / h[j]
    mom = np.zeros((n, k))
    if n > 2:
        upper = np.empty(n - 2)  # the eliminated system's super-diagonal and right side
        rhs = np.empty((n - 2, k))
        for i in range(n - 2):
            diag = 2.0 * (h[i] + h[i + 1])
            if i > 0:
                diag -= h[i] * upper[i - 1]
            upper[i] = h[i + 1] / diag
            for c in range(k):
                r = 6.0 * (dy[i + 1, c] - dy[i, c])
                if i > 0:
                    r -= h[i] * rhs[i - 1, c]
                rhs[i, c] = r / diag
        for c in range(k):
            mom[n - 2, c] = rhs[n - 3, c]
        for i in range(n - 4, -1, -1):
            for c in range(k):
                mom[i + 1, c] = rhs[i, c] - upper[i] * mom[i + 2, c]
    B = np.empty((n - 1, k))
    C = np.empty((n - 1, k))
    D = np.empty((n - 1, k))
    for j in range(n - 1):
        for c in range(k):
            B[j, c] = dy[j, c] - h[j] * (2.0 * mom[j, c] + mom[j + 1, c]) / 6.0
            C[j, c] = 0.5 * mom[j, c]
            D[j, c] = (mom[j + 1, c] - mom[j, c]) / (6.0 * h[j])
    return B, C, D


@njit(**_JIT)
def _stationary(b3: float, b2: float, b1: float, h: float) -> tuple[float, float]:
    """The roots t in (0, h) of S'(t) = b1 + 2 b2 t + 3 b3 t^2, 0.0 for each one missing
    (which only repeats a knot): the cancellation-free pair t1 = q / a, t2 = c / q,
    q = -(b + sign(b) sqrt(b^2 - 4ac)) / 2 with a = 3 b3, b = 2 b2, c = b1 (t2 is the root
    of the linear case a = 0)."""
    a, b, c = 3.0 * b3, 2.0 * b2, b1
    q = -0.5 * (b + math.copysign(math.sqrt(b * b - 4.0 * a * c), b))
    t1 = q / a
    t2 = c / q
    if not (t1 > 0.0 and t1 < h):  # (NaN, where b^2 < 4ac, compares False)
        t1 = 0.0
    if not (t2 > 0.0 and t2 < h):
        t2 = 0.0
    return t1, t2


@njit(**_JIT)
def _argmin(v: np.ndarray) -> int:
    """np.argmin: the first smallest entry (the first NaN if there is one)."""
    k = 0
    for i in range(v.shape[0]):
        if math.isnan(v[i]):
            return i
        if v[i] < v[k]:
            k = i
    return k


@njit(**_JIT)
def _zoom(values: np.ndarray, out: np.ndarray, at: int) -> int:
    """Zoom grids (into ``out`` from ``at``) over the four dense-grid intervals around the
    smallest value and around the smallest one away from it (a narrow dip can hide next to
    a node that is not the smallest, and the two ends of a curve often tie)."""
    n = values.shape[0]
    k1 = _argmin(values)
    rest = values.copy()
    rest[max(k1 - 4, 0):k1 + 5] = math.inf
    k2 = _argmin(rest)
    for k in (k1, k2):
        lo = max(k - 2, 0) / (n - 1)
        hi = min(k + 2, n - 1) / (n - 1)
        for j in range(_ZOOM_POINTS):
            out[at] = lo + (hi - lo) * (j / (_ZOOM_POINTS - 1))
            at += 1
    return at


@njit(**_JIT)
def _parabola_min(v: np.ndarray) -> float:
    """Smallest value, refined by the parabola through it and its two neighbours."""
    k = _argmin(v)
    best = v[k]
    if 0 < k < v.shape[0] - 1:
        denom = v[k - 1] - 2.0 * v[k] + v[k + 1]
        if denom > 0.0:
            d = v[k - 1] - v[k + 1]
            best = min(best, v[k] - 0.125 * (d * d) / denom)
    return best


@njit(**_JIT)
def _min(v: np.ndarray) -> float:
    """np.min (NaN if there is one)."""
    return v[_argmin(v)]


@njit(**_JIT)
def curve_speed(power: np.ndarray, consts: np.ndarray, rule: np.ndarray) -> np.ndarray:
    """Largest constant pseudovelocity on the Bezier curve with power-basis matrix ``power``
    (6, 8), the paper's way (Algorithm 1 steps 6-7) plus a check; ``consts`` as
    :func:`_limits_at`, ``rule`` as :func:`_knot_step`.

    One array: (sd, sd_kin, sd_boundary, sd_dyn, sd_paper, nk, np), then the nk knots, then
    np ADLC peaks as (s, wheel, torque at sd_dyn_0) (planner.curve_speed.curve_speed gives
    them names).
    """
    nd = _DENSE_POINTS
    dense = np.empty((nd, 7))
    at_dense = np.empty(nd)
    for i in range(nd):
        at_dense[i] = i / (nd - 1)
    _limits_at(power, at_dense, consts, dense)
    # Step 1: knots spaced by curvature, the limits there (and on the check's zoom grids,
    # in the same pass over the curve), splines of sd_max, b and c through them.
    knots = _knots(np.abs(dense[:, 6]), rule)
    nk = knots.shape[0]
    zoom_at = np.empty(4 * _ZOOM_POINTS)
    _zoom(dense[:, 0], zoom_at, 0)
    _zoom(dense[:, 1], zoom_at, 2 * _ZOOM_POINTS)
    at_knots = np.empty((nk, 7))
    _limits_at(power, knots, consts, at_knots)
    zoomed = np.empty((4 * _ZOOM_POINTS, 7))
    _limits_at(power, zoom_at, consts, zoomed)

    y = np.empty((nk, 5))  # sd_max, b_1, b_2, c_1, c_2
    y[:, 0] = at_knots[:, 0]
    y[:, 1:] = at_knots[:, 2:6]
    B, C, D = _natural_spline(knots, y)
    # Step 2: sd_kin = the global minimum of the sd_max spline, over its knots and
    # stationary points.
    sd_kin = _min(y[:, 0])
    for j in range(nk - 1):
        for t in _stationary(D[j, 0], C[j, 0], B[j, 0], knots[j + 1] - knots[j]):
            v = y[j, 0] + t * (B[j, 0] + t * (C[j, 0] + t * D[j, 0]))
            if v < sd_kin or math.isnan(v):
                sd_kin = v

    # Step 3: eq. 24 at s = 0 and s = 1 (the dense grid's ends).
    sd_boundary = min(dense[0, 1], dense[nd - 1, 1])
    sd0 = sd_kin if not sd_boundary < sd_kin else sd_boundary

    # Step 4: the ADLC, tau_i = b_i sd0^2 + c_i sd0 as one spline per wheel (its
    # coefficients the same combination of b_i's and c_i's); wherever one of its knots or
    # stationary points has |tau_i| > tau_max_i, eq. 24 solved with the splines' b_i, c_i
    # there gives sd_dyn_k.  Rows as planner.spline's critical points: the nk knots, then
    # each interval's first root, then its second.
    sq = sd0 * sd0
    tau = consts[9:11]
    rows = 3 * nk - 2
    peak_s = np.full((rows, 2), np.nan)  # NaN: no peak at (row, wheel)
    peak_tau = np.empty((rows, 2))
    sd_dyn = math.inf
    for row in range(rows):
        for w in range(2):
            j, t = 0, 0.0
            if row < nk:
                s = knots[row]
            else:
                j = (row - nk) % (nk - 1)
                roots = _stationary(sq * D[j, 1 + w] + sd0 * D[j, 3 + w],
                                    sq * C[j, 1 + w] + sd0 * C[j, 3 + w],
                                    sq * B[j, 1 + w] + sd0 * B[j, 3 + w],
                                    knots[j + 1] - knots[j])
                t = roots[0] if row < 2 * nk - 1 else roots[1]
                s = knots[j] + t
            if row < nk:
                val = sq * y[row, 1 + w] + sd0 * y[row, 3 + w]
            else:
                val = (sq * y[j, 1 + w] + sd0 * y[j, 3 + w]) + t * (
                    (sq * B[j, 1 + w] + sd0 * B[j, 3 + w]) + t * (
                        (sq * C[j, 1 + w] + sd0 * C[j, 3 + w])
                        + t * (sq * D[j, 1 + w] + sd0 * D[j, 3 + w])))
            if not abs(val) > tau[w] * (1.0 + 1e-9):
                continue
            i = min(max(_search(knots, s, True) - 1, 0), nk - 2)  # (s's interval, found again)
            u = s - knots[i]
            bw = y[i, 1 + w] + u * (B[i, 1 + w] + u * (C[i, 1 + w] + u * D[i, 1 + w]))
            cw = y[i, 3 + w] + u * (B[i, 3 + w] + u * (C[i, 3 + w] + u * D[i, 3 + w]))
            peak_s[row, w] = s
            peak_tau[row, w] = val
            sd_k = _first_violation(bw, cw, tau[w])
            if sd_k < sd_dyn or math.isnan(sd_k):
                sd_dyn = sd_k
    sd_paper = sd_dyn if sd_dyn < sd0 else sd0

    # The check against the true functions: the dense grid and the zoomed minima.
    z = _ZOOM_POINTS
    kin_true = min(_min(dense[:, 0]), min(_parabola_min(zoomed[:z, 0]),
                                          _parabola_min(zoomed[z:2 * z, 0])))
    dyn_true = min(_min(dense[:, 1]), min(_parabola_min(zoomed[2 * z:3 * z, 1]),
                                          _parabola_min(zoomed[3 * z:, 1])))
    # A hair below the kinematic minimum, so that rounding never lifts a wheel above qd_max.
    sd = min(sd_paper, kin_true * (1.0 - 1e-9), dyn_true)
    count = 0
    for row in range(rows):
        for w in range(2):
            count += 0 if math.isnan(peak_s[row, w]) else 1
    out = np.empty(7 + nk + 3 * count)
    out[0], out[1], out[2], out[3], out[4] = sd, sd_kin, sd_boundary, sd_dyn, sd_paper
    out[5], out[6] = nk, count
    out[7:7 + nk] = knots
    at = 7 + nk
    for row in range(rows):
        for w in range(2):
            if not math.isnan(peak_s[row, w]):
                out[at], out[at + 1], out[at + 2] = peak_s[row, w], w, peak_tau[row, w]
                at += 3
    return out
