"""Plate-contact root finding: the first time a falling parabola meets the sinusoidal plate.

Kernel contract
---------------
A bead (or cluster) in free flight has, in the diameter-independent coordinate z,

    z_b(t) = z0 + v0 (t - t0) - g (t - t0)^2 / 2          (t >= t0)

and the plate z_p(t) = A sin(w t).  We need the *first* t >= ts (ts >= t0 is the current
time, the bead is not below the plate there) at which the gap f(t) = z_b(t) - z_p(t)
reaches zero.  Missing it lets a bead pass through the plate, so the search is built to
never skip a root:

Guarantee (conservative advancement).  At a point t_k with f_k = f(t_k) >= 0 and
f'_k = f'(t_k), choose a window W and bound the curvature of f on [t_k, t_k + W]:

    -f''(s) = g - A w^2 sin(w s)  <=  M_W := g - A w^2 * min_{[t_k, t_k+W]} sin(w s)

(the minimum of sin over an interval is computed exactly, up to the rounding of the
phase w s).  Then, on the window,

    f(t_k + h) >= q(h) := f_k + f'_k h - M_W h^2 / 2 .

Let h* be the first h > 0 where q becomes negative (or W if q stays >= 0 on the window).
f cannot vanish (cross) before t_k + h*, so stepping to t_{k+1} = t_k + h* never jumps over
a root.  The iterates increase monotonically towards the first root from below.  Near a
transversal root q matches f to O(h^2), so convergence is quadratic there (Newton-like);
near a grazing touch it is geometric.  The window follows the step (W ~ 2 h*), so the
curvature bound is local and tight.  The search stops when

* f_k <= tol_z and f'_k < 0  (the bead is within tol_z of the plate and approaching), or
* the bound cannot certify progress beyond the time resolution (h* < tol_t + a few ulp
  of t): then f_k <= |f'_k| h* + M h*^2 / 2, a contact within that resolution (this also
  covers touching contacts with zero relative velocity);

and it always terminates before t_max = t0 + (v0 + sqrt(v0^2 + 2 g (z0 + A))) / g, the time
the free parabola reaches -A, the plate's lowest point (a hard upper bound on the first root).
With A = 0 the root of the parabola is solved in closed form.

The only approximation is tol_z: a grazing trajectory that dips to within tol_z of the plate
without touching it is reported as a contact with (near-)zero approach speed.
"""
from __future__ import annotations

import math

from beadcol.common.jit import jit_ieee as jit

TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / TWO_PI
_MAX_ITER = 100000

# ---- the plate's sine: plate_sincos
# pi/2 in two parts (fdlibm's pio2_1, 33 significant bits, and its tail pio2_1t): n * _PIO2_1
# is exact for |n| < 2^20, so the reduced argument is exact to ~|n| 1e-27 rad
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_1T = 6.07710050650619224932e-11
_INV_PIO2 = 6.36619772367581382433e-01
_SINCOS_FAST_MAX = 8.0e5  # |x| below 2^19 pi/2 = 8.24e5: |n| < 2^19
# fdlibm's __kernel_sin and __kernel_cos minimax coefficients on [-pi/4, pi/4] (< 1 ulp)
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


@jit
def plate_sincos(x):
    """``(sin x, cos x)`` of a plate phase x = w t (rad): the one definition of the plate.

    Every kernel evaluates the plate's position, velocity and acceleration through this
    function, so they all see the same plate to the last bit (the contact search, the
    collision, the take-off window, the samples).  Inline arithmetic, branch-free: ~3x
    cheaper than libm's sin and cos in the event loop, which also spill the loop's live
    registers around each call.  Cody-Waite reduction by pi/2 (exact for |x| < 8e5 rad,
    i.e. 6300 s at 20 Hz; beyond that libm's sin and cos), then fdlibm's kernels on
    [-pi/4, pi/4].  Error <= 2 ulp of 1 (2.2e-16) against libm (tested), below the
    rounding of the phase x itself (ulp(x) ~ 1e-11 rad at x ~ 1e5).
    """
    if not (abs(x) < _SINCOS_FAST_MAX):
        return math.sin(x), math.cos(x)
    n = math.floor(x * _INV_PIO2 + 0.5)
    r = (x - n * _PIO2_1) - n * _PIO2_1T
    z = r * r
    # Estrin's scheme (z^2, z^4 in parallel): half the dependency chain of Horner's -- the
    # contact search's iterations are latency-bound
    z2 = z * z
    z4 = z2 * z2
    ps = (_S1 + _S2 * z) + z2 * (_S3 + _S4 * z) + z4 * (_S5 + _S6 * z)
    pc = (_C1 + _C2 * z) + z2 * (_C3 + _C4 * z) + z4 * (_C5 + _C6 * z)
    s = r + (r * z) * ps
    c = (1.0 - 0.5 * z) + z2 * pc
    q = int(n)
    sq = c if (q & 1) else s
    cq = s if (q & 1) else c
    if q & 2:
        sq = -sq
    if (q + 1) & 2:
        cq = -cq
    return sq, cq


@jit
def plate_sin(x):
    """sin of a plate phase (see :func:`plate_sincos`)."""
    return plate_sincos(x)[0]


@jit
def _mod2pi(x):
    """x modulo 2 pi in [0, 2 pi) (floor form: a few ns; numba's float % calls x87 fprem).

    Absolute error ~ ulp(x): ~1e-10 rad at x ~ 1e6 (10^4 s at 20 Hz), far below the
    resolution of the phase itself.
    """
    r = x - TWO_PI * math.floor(x * _INV_TWO_PI)  # (times 1/(2 pi): no division; an
    # off-by-one floor at a period boundary leaves r just below 0 or at 2 pi, clamped below)
    if r < 0.0:
        r = 0.0
    elif r >= TWO_PI:
        r = 0.0
    return r


@jit
def _min_sin_from(p1, s1, dp):
    """min of sin over [p1, p1 + dp] (dp >= 0), given s1 = sin(p1).

    -1 when the interval holds a minimum of sin (a phase 3 pi/2 mod 2 pi, located to the
    rounding of the phase, see :func:`_mod2pi`), else the smaller end value.
    """
    if dp >= TWO_PI:
        return -1.0
    if _mod2pi(1.5 * math.pi - p1) <= dp:
        return -1.0
    s2 = plate_sin(p1 + dp)
    return s1 if s1 < s2 else s2


@jit
def _min_sin_bound(p1, s1, c1, dp):
    """A lower bound of sin over [p1, p1 + dp] (dp >= 0), given s1 = sin(p1), c1 = cos(p1).

    Short windows (dp <= 1/4 rad, where the plate-contact search spends most steps):
    sin(p1 + x) >= s1 + c1 x - x^2 / 2 on [0, dp] (Taylor with |sin''| <= 1), a concave
    parabola whose minimum is at an end -- no further sine evaluation, and at most
    dp^2 / 2 <= 0.03 below the true minimum.  Longer windows: the exact minimum.
    """
    if dp <= 0.25:
        e = s1 + (c1 - 0.5 * dp) * dp
        m = s1 if s1 < e else e
        return m if m > -1.0 else -1.0
    return _min_sin_from(p1, s1, dp)


@jit
def min_sin(w, t1, t2):
    """min of sin(w s) over s in [t1, t2] (w > 0, t2 >= t1)."""
    p1 = w * t1
    return _min_sin_from(p1, plate_sin(p1), w * (t2 - t1))


@jit
def _first_neg(f, fp, M, W):
    """First h in (0, W] where f + fp h - M h^2/2 < 0, or W if none (f >= 0).

    Approaching (fp < 0) with |M| f << fp^2 -- the quadratic convergence onto a transversal
    root -- it returns a lower bound of that h without the square root (which is half the
    latency of a search iteration): sqrt(fp^2 + 2 M f) <= |fp| + M f / |fp| (either sign
    of M) gives h >= 2 f |fp| / (2 fp^2 + M f), within ~(M f / fp^2)^2 / 4 of h
    (relative), and a shorter step is still a certified one.
    """
    if fp < 0.0:
        mf = M * f
        if abs(mf) < 0.005 * (fp * fp):
            h = 2.0 * f * (-fp) / (2.0 * (fp * fp) + mf)
            return h if h < W else W
    if M > 0.0:
        disc = fp * fp + 2.0 * M * f
        if fp < 0.0:
            # cancellation-free form when fp < 0: h = 2 f / (sqrt(disc) - fp)
            s = math.sqrt(disc) - fp
            h = 2.0 * f / s if s > 0.0 else 0.0
        else:
            h = (fp + math.sqrt(disc)) / M
        return h if h < W else W
    if M == 0.0:
        if fp >= 0.0:
            return W
        h = f / (-fp)
        return h if h < W else W
    # M < 0: convex lower bound; it goes negative only if fp < 0 and discriminant >= 0
    if fp >= 0.0:
        return W
    disc = fp * fp + 2.0 * M * f
    if disc < 0.0:
        return W
    s = math.sqrt(disc) - fp
    h = 2.0 * f / s if s > 0.0 else 0.0
    return h if h < W else W


@jit
def _descend_to(t0, z0, v0, g, level):
    """Time of the descending passage of the parabola (t0, z0, v0) through ``level``."""
    disc = v0 * v0 + 2.0 * g * (z0 - level)
    if disc < 0.0:
        disc = 0.0
    return t0 + (v0 + math.sqrt(disc)) / g


@jit
def plate_root(t0, z0, v0, ts, A, w, g, tol_z, tol_t):
    """First contact time (>= ts) of the parabola (t0, z0, v0) with A sin(w t).

    Returns ``(t_hit, iterations)``.  See the module docstring for the guarantee.
    ``tol_z`` (m) is the contact distance, ``tol_t`` (s) the smallest certified step.
    """
    t, it, found = plate_root_steps(t0, z0, v0, ts, A, w, g, tol_z, tol_t, _MAX_ITER)
    return t, it


@jit
def plate_root_steps(t0, z0, v0, ts, A, w, g, tol_z, tol_t, max_steps):
    """:func:`plate_root` with at most ``max_steps`` certified advances of t.

    Returns ``(t, iterations, found)``.  ``found``: t is the contact.  Otherwise t is a
    certified lower bound (no contact in [ts, t)) from which the search can resume later:
    the event queue holds it, and most such searches are never resumed because the bead
    meets its neighbour first.
    """
    if A == 0.0:
        # closed form: z0 + v0 s - g s^2/2 = 0, first root s >= ts - t0
        disc = v0 * v0 + 2.0 * g * z0
        if disc < 0.0:
            disc = 0.0
        sq = math.sqrt(disc)
        # larger root (the other is <= 0 when z0 >= 0); cancellation-free
        if v0 >= 0.0:
            s = (v0 + sq) / g
        else:
            s = 2.0 * z0 / (sq - v0) if (sq - v0) > 0.0 else 0.0
        te = t0 + s
        return (te if te > ts else ts), 1, True
    Aw2 = A * w * w
    Mmax = g + Aw2  # the largest |curvature bound| any window can give
    # hard upper bound: the parabola reaches the plate's lowest level -A
    t_max = _descend_to(t0, z0, v0, g, -A)
    t = ts
    quarter = 0.25 * TWO_PI / w
    W = t_max - t
    if W > quarter:
        W = quarter
    if W <= 0.0:
        return t, 0, True
    steps = 0
    st = 0.0
    ct = 0.0
    f = 0.0
    fp = 0.0
    fresh = False  # f, fp and sin(w t) are up to date for the current t
    for it in range(_MAX_ITER):
        if not fresh:
            dt = t - t0
            zb = z0 + v0 * dt - 0.5 * g * dt * dt
            if zb > A:
                # far field: above the plate's highest level the gap cannot close; jump to the
                # (closed-form) time the parabola comes back down to +A
                tj = _descend_to(t0, z0, v0, g, A)
                if tj > t:
                    t = tj
                    W = quarter
                    if W > t_max - t:
                        W = t_max - t if t_max > t else tol_t
                    dt = t - t0
                    zb = z0 + v0 * dt - 0.5 * g * dt * dt
            st, ct = plate_sincos(w * t)
            f = zb - A * st
            fp = v0 - g * dt - A * w * ct
            if f < 0.0:
                f = 0.0  # rounding: the bead is never below the plate between certified steps
            fresh = True
            if f <= tol_z and fp < 0.0:
                return t, it, True
            if t >= t_max:
                return t_max, it, True
            if steps >= max_steps:
                return t, it, False
        # time resolution here: tol_t or a few ulp of t, whichever is larger
        res = tol_t + 8.9e-16 * abs(t)
        dp = w * ((t + W) - t)
        Mw = g - Aw2 * _min_sin_bound(w * t, st, ct, dp)
        h = _first_neg(f, fp, Mw, W)
        if h < 0.25 * W and W > res and Mmax * h > 0.05 * abs(fp):
            # the window is pessimistic for this step: tighten it around the step and retry.
            # Not when the curvature hardly matters for the step (|M| h << |f'| for every
            # possible M, |M| <= g + A w^2: the step is ~ f / |f'| whatever the window, as in
            # the quadratic convergence onto a transversal root, where retries were a third
            # of all passes and changed nothing)
            W = 2.0 * h if 2.0 * h > res else res
            continue
        if h < res:
            # no progress can be certified beyond the time resolution: f <= |f'| res + M res^2/2,
            # i.e. the bead touches the plate within the resolution
            return t, it, True
        if fp < 0.0 and dp <= 0.25:
            # The contact at t + h, certified without evaluating the plate there.  On the
            # window -f'' >= m = g - A w^2 smax (smax: the Taylor upper bound of sin, the mirror
            # of _min_sin_bound), so f(t + h) <= f + f' h - m h^2 / 2 and f'(t + h) <= f' - m h;
            # f(t + h) >= 0 as h is certified.  When these put f(t + h) within tol_z / 2 and
            # keep f' < 0 there, the evaluation at t + h would return t + h as the contact
            # (f <= tol_z, f' < 0): return it now -- the same time, one plate evaluation (a
            # search iteration's whole latency) less per search.
            smax = st + (ct + 0.5 * dp) * dp
            if smax < st:
                smax = st
            if smax > 1.0:
                smax = 1.0
            m = g - Aw2 * smax
            tn = t + h
            if tn < t_max and f + fp * h - 0.5 * m * h * h <= 0.5 * tol_z and fp - m * h < 0.5 * fp:
                return tn, it + 1, True
        t = t + h
        steps += 1
        fresh = False
        if t > t_max:
            t = t_max
        W = 2.0 * h
        if W > quarter:
            W = quarter
        if W > t_max - t:
            W = t_max - t if t_max > t else tol_t
    return t, _MAX_ITER, True


@jit
def plate_root_bruteforce(t0, z0, v0, ts, A, w, g, n_samples):
    """Reference: first sign change of f on a uniform grid over [ts, t_max], then bisection.

    ``n_samples`` grid points cover the part of the flight inside the plate's band
    [-A, A] (above it the gap is trivially positive).  Used only by the tests.  It can miss a dip of depth below (g + A w^2) h^2 / 8 between
    two grid points (h the grid step); the tests account for that.
    """
    t_max = _descend_to(t0, z0, v0, g, -A)
    if t_max <= ts:
        return ts
    t_top = _descend_to(t0, z0, v0, g, A)
    d0 = ts - t0
    if z0 + v0 * d0 - 0.5 * g * d0 * d0 > A and t_top > ts:
        ts = t_top  # above the plate's highest point the gap is positive
    h = (t_max - ts) / n_samples
    prev_t = ts
    for k in range(1, n_samples + 1):
        t = ts + k * h
        dt = t - t0
        f = z0 + v0 * dt - 0.5 * g * dt * dt - A * plate_sin(w * t)
        if f < 0.0:
            lo = prev_t
            hi = t
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                dm = mid - t0
                fm = z0 + v0 * dm - 0.5 * g * dm * dm - A * plate_sin(w * mid)
                if fm < 0.0:
                    hi = mid
                else:
                    lo = mid
                if hi - lo <= 1e-15 * max(1.0, abs(hi)):
                    break
            return 0.5 * (lo + hi)
        prev_t = t
    return t_max


@jit
def _in_takeoff_window(t, w, gamma, margin):
    """``(inside, phase, phi_off)``: is t inside the take-off window (less its last margin)?

    The window is where the plate's downward acceleration exceeds g, A w^2 sin(w t) >= g,
    i.e. sin(w t) >= 1/gamma: phases [phi_off, pi - phi_off] with phi_off = arcsin(1/gamma).
    Its entry is decided by that sine itself (:func:`plate_sin`), not by comparing the
    phase with phi_off: the two can disagree by an ulp at the entry, and a body taking off
    where one says "inside" and landing where the other says "outside" would take off and
    land again at the same instant forever (seen in the stress runs at gamma = 1.05).  The
    last ``margin`` (s) of the window counts as outside (see :func:`takeoff_time`).
    """
    inv = 1.0 / gamma
    phi_off = math.asin(inv)
    ph = _mod2pi(w * t)
    inside = ph < math.pi - phi_off - margin * w and plate_sin(w * t) >= inv
    return inside, ph, phi_off


@jit
def takeoff_time(t, w, gamma, margin):
    """First time >= t at which a body resting on the plate leaves it.

    It leaves when the plate's downward acceleration exceeds g: A w^2 sin(w t) >= g, i.e.
    sin(w t) >= 1/gamma, entered at phase phi_off = arcsin(1/gamma).  Inside the window
    [phi_off, pi - phi_off - margin) it leaves at once (returns t); see
    :func:`_in_takeoff_window` for the test.  The returned time is nudged so that
    sin(w t_off) >= 1/gamma holds in floating point.  Returns inf when gamma < 1 (nothing
    ever leaves the plate).
    """
    if gamma < 1.0:
        return math.inf
    inside, ph, phi_off = _in_takeoff_window(t, w, gamma, margin)
    if inside:
        return t
    inv = 1.0 / gamma
    d = phi_off - ph
    # at the entry to rounding (the phase already past phi_off while the sine is still
    # below 1/gamma): the nudge below finds the first time the sine says so, not the next
    # period's entry
    if d <= 0.0 and d > -(8.9e-16 * abs(w * t) + 1e-15):
        d = 0.0
    else:
        d = _mod2pi(d)
    t_off = t + d / w
    k = 0
    while plate_sin(w * t_off) < inv and k < 64:
        t_off = t_off + (1e-15 * (1.0 + abs(t_off))) * (2.0 ** k)
        k += 1
    return t_off


@jit
def window_end(t, w, gamma):
    """End of the take-off window containing t (or t itself when t is outside one).

    Inside the window [phi_off, pi - phi_off] the plate decelerates faster than g, so a
    body that leaves the plate there with the plate's velocity separates from it
    (f'' > 0): its next contact is after the window's end.  Starting the contact search
    there avoids a search from a point where f = f' = f'' = 0 to rounding.  Inside is
    decided as in :func:`_in_takeoff_window` (with no margin).
    """
    if gamma < 1.0:
        return t
    inside, ph, phi_off = _in_takeoff_window(t, w, gamma, 0.0)
    if inside:
        te = t + (math.pi - phi_off - ph) / w
        return te if te > t else t
    return t


@jit
def can_rest(t, w, gamma, margin):
    """True when a body with the plate's velocity at time t stays on it (not in the take-off
    window less its last margin: the complement of :func:`takeoff_time` leaving at once)."""
    if gamma < 1.0:
        return True
    inside, ph, phi_off = _in_takeoff_window(t, w, gamma, margin)
    return not inside
