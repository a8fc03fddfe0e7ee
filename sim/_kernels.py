"""The event-driven column: nopython kernels over flat arrays.

This is the jitted main body of :func:`sim.simulate`; nothing here validates, draws random
numbers, logs or does I/O.  The Python layer (:mod:`sim._engine`) allocates every array,
calls :func:`run_batch` repeatedly (progress, Ctrl-C, buffer flushing, invariant checks
between batches) and turns the accumulators into observables.

Model (Luding et al. 1994, Sec. III and Appendix A)
---------------------------------------------------
Diameter-independent coordinates z_k (bead k = 0..N-1 from the bottom; the paper's
z_i = z*_i - (i - 1) d - d/2): beads k-1 and k touch when z_k = z_{k-1}, bead 0 touches the
plate when z_0 = A sin(w t).  Each bead stores its state (tr, zr, vr) at its last change and
flies ballistically from there, so an event costs O(1) state updates plus O(log N) for the
event queue, whatever N is.

Slots.  Slot s = 0 is the contact of bead 0 with the plate; slot s >= 1 the contact of beads
s-1 and s.  bond[s] = 1 when that contact is closed (the two objects move together: a
cluster).  A run of bonded slots is a cluster; bond[0] = 1 means the cluster holding bead 0
rests on the plate and moves with it (``nplate`` beads).  An open slot carries the time of
its next event; slot 0 carries the take-off time while beads rest on the plate.  The queue is
a tournament tree over the slots (O(log N) update, O(1) minimum), holding each match's
winner and its time.  A plate-contact slot may hold a certified lower bound instead of the
contact time (``lazy``): the search runs only if the bound comes up first (_plate_search).

Contact height.  When two objects meet, the rounding of the event time leaves their computed
heights ~|u| ulp(t) apart; both are put at the slower one's height, and the faster one's
speed is shifted to keep its u^2/2 + g z: energy is not changed by rounding of event times
(4e-14 over 10^7 elastic events).

Collisions.  The objects that meet, plus the plate when a cluster rests on it or is hit by
it, form the contact set.  The LRV cascade (Appendix A) repeatedly collides the contact pair
with the largest approach speed dv (binary collision matrices, Eqs. 4, 5: restitution eps
between beads, eps_p with the plate of infinite mass) until every dv <= v_c; contacts with
|dv| <= v_c then close (their beads merge, momentum conserved, or take the plate's velocity
when they rest on the plate), the others open.  ICW (Bernu & Mazighi) is the alternative:
ordered sweeps outward from the contact that started the event, repeated until every
dv <= v_c.

Observables are streamed: time integrals of z (h_cm, dilatation) and of the energy are exact
for ballistic and plate-bound segments and accumulated lazily per bead; sampled observables
(profiles, c.m. samples, frames) are taken at regular times between events.
"""
from __future__ import annotations

import math

import numpy as np

from beadcol.common.jit import drop_stale_cache, jit_ieee as jit
from beadcol.sim._roots import (_descend_to, can_rest, plate_root, plate_root_steps, plate_sin, plate_sincos,
                        takeoff_time, window_end)

# run_batch compiles _roots' kernels into itself; numba's cache would not notice their edits
drop_stale_cache(__file__, ("_kernels", "_roots"))

# certified advances a plate-contact search makes when its slot is rescheduled; if it has
# not converged by then the queue holds the bound reached (see _plate_search)
PROBE_STEPS = 1

# LRV cascades over more contacts than this pick the largest approach speed from a
# tournament tree (O(log m) per binary collision) instead of a candidate list (see resolve)
LRV_TREE_MIN = 24

# ---- float parameters: prm[...]
P_A = 0          # plate amplitude (m)
P_W = 1          # angular frequency (rad/s)
P_G = 2          # gravity (m/s^2)
P_EPS = 3        # restitution bead-bead
P_EPSP = 4       # restitution bead-plate
P_VC = 5         # cutoff velocity (m/s)
P_TOLZ = 6       # plate contact distance tolerance (m)
P_TOLT = 7       # plate root time resolution (s)
P_GAMMA = 8      # A w^2 / g
P_MARGIN = 9     # take-off window end margin (s)
P_TAVG = 10      # averaging starts (s)
P_TEND = 11      # run ends (s)
P_SDT = 12       # sampling interval for profiles / c.m. samples (s), 0 = off
P_FDT = 13       # trajectory frame interval (s), 0 = off
P_D = 14         # bead diameter (m)
P_ZMIN = 15      # profile grid: lower edge of bin 0 (m, diameter-dependent z*)
P_DZ = 16        # profile grid: bin width (m)
N_PRM = 17

# ---- int options: opt[...]
O_METHOD = 0     # 0 = LRV, 1 = ICW
O_NBINS = 1      # profile bins (0 = no profiles)
O_REC_COLL = 2   # record every binary collision (t, slot, dv)
O_REC_IMP = 3    # record plate impacts of the lowest object (t, dv)
O_REC_DT = 4     # record event intervals
O_TRAJ_EV = 5    # record a trajectory row at every event
O_REC_CM = 6     # record c.m. samples at the sampling interval
O_LRV_CAP = 7    # max binary collisions in one cascade
O_GENERIC = 8    # 1 = no special path for binary bead-bead collisions (tests: same results)
O_MAX_BINARY = 9  # a call returns (ST_BUDGET) after this many binary collisions (0: no limit)
N_OPT = 10

# ---- int state / counters: ist[...]
I_NPLATE = 0
I_EVENTS = 1
I_PLATE_COLL = 2
I_BB_COLL = 3
I_TAKEOFF = 4
I_MERGES = 5
I_LRV_CAPPED = 6
I_ROOT_ITERS = 7
I_ZERO_DT = 8
I_STATUS = 9
I_C_COLL = 10    # fill counts of the output buffers
I_C_IMP = 11
I_C_DT = 12
I_C_FRAME = 13
I_C_CM = 14
I_ROOT_CALLS = 15
I_MAX_CASCADE = 16
I_BINARY = 17    # binary collisions (all cascades)
N_IST = 18

# ---- float accumulators: acc[...]
A_ZSUM = 0       # int sum_k z_k dt   (reduced coordinates) over the averaging window
A_Z1 = 1         # int z_0 dt
A_ZN = 2         # int z_{N-1} dt
A_E = 3          # int E dt  (E per unit mass, J/kg, zero with all beads at rest on the plate's mean position)
A_WIN = 4        # work done by the plate (J/kg)
A_WDISS = 5      # energy dissipated in collisions and merges (J/kg)
A_PROF_N = 6     # number of profile samples taken
N_ACC = 7

# ---- clock[...]
C_NOW = 0        # time reached (s)
C_NEXT_S = 1     # next sample time
C_NEXT_F = 2     # next frame time
C_LAST_EV = 3    # time of the last event
N_CLOCK = 4

ST_DONE = 0      # reached t_end
ST_BUDGET = 1    # event budget of this batch used up
ST_FULL = 2      # an output buffer is full: flush and call again

INF = math.inf


# Performance note.  Every numba call that receives an array reference-counts it (an atomic
# increment and decrement in NRT), and LLVM's refcount pruning cannot remove those pairs in
# a loop as branchy as run_batch: with array-taking helpers they cost ~80% of an event.  So
# the helpers called per event take and return scalars only, and run_batch does its own
# array reads and writes (queue updates, flushes, rescheduling) inline.
# Three more costs of a fluidized event: libm's sin and cos (~30% of it; sim._roots.plate_sincos
# is inline arithmetic); numba's default error model, which tests every division for zero
# (the kernels use common.jit.jit_ieee); and data-dependent branches that mispredict --
# which of two beads is slower, whether two beads approach, after how many levels the tree
# replay stops -- so those are computed both ways and selected.  Not every branch-free
# rewrite pays: the path replay's branch-free form is ~2% slower than its branchy one.  Compare variants with interleaved runs and
# the thread's CPU time (SimResult.cpu_s): the noise between identical builds is ~1.5%.


@jit
def tree_build(tree, tree_t, leaf_base):
    """Play every match of the tournament tree from its leaves (tree_t[leaf_base + s])."""
    for s in range(leaf_base):
        tree[leaf_base + s] = s
    for i in range(leaf_base - 1, 0, -1):
        l = 2 * i
        if tree_t[l] <= tree_t[l + 1]:
            tree[i] = tree[l]
            tree_t[i] = tree_t[l]
        else:
            tree[i] = tree[l + 1]
            tree_t[i] = tree_t[l + 1]


@jit
def _ballistic(t, trk, zrk, vrk, g):
    d = t - trk
    return zrk + vrk * d - 0.5 * g * d * d


@jit
def _pos(k, t, tr, zr, vr, nplate, A, w, g):
    if k < nplate:
        return A * plate_sin(w * t)
    return _ballistic(t, tr[k], zr[k], vr[k], g)


@jit
def _vel(k, t, tr, vr, nplate, A, w, g):
    if k < nplate:
        return A * w * plate_sincos(w * t)[1]
    return vr[k] - g * (t - tr[k])


@jit
def _contact_speed(uk, vrk, zrk, zc, g):
    """Speed of a ballistic bead put at the contact height zc (its velocity at t is uk).

    Its computed height differs from zc by rounding (~ |u| ulp(t)); the speed is taken from
    energy conservation since its reference state, u^2 = vr^2 + 2 g (zr - zc), with uk's
    sign: no energy drift from the rounding of event times, nor from the evaluation of the
    flight at t (keeping the evaluated u^2/2 + g z left a bias of ~1e-18 J/kg per event).
    uk is kept when it is 0 or the square would be negative (rounding near an apex).
    """
    if uk != 0.0:
        q = vrk * vrk + 2.0 * g * (zrk - zc)
        if q > 0.0:
            return math.copysign(math.sqrt(q), uk)
    return uk


@jit
def _pair_time(t, tr_l, zr_l, vr_l, tr_s, zr_s, vr_s, g):
    """Contact time (>= t) of two ballistic beads, lower (``*_l``) and upper (``*_s``):
    under the same gravity their gap closes linearly.  inf when they do not approach."""
    gap = _ballistic(t, tr_s, zr_s, vr_s, g) - _ballistic(t, tr_l, zr_l, vr_l, g)
    u = (vr_l - g * (t - tr_l)) - (vr_s - g * (t - tr_s))
    # computed, then selected without branches (approaching or not is data-dependent;
    # u = 0 gives inf or nan, not selected)
    th = t + gap / u
    th = t if gap <= 0.0 else th
    return INF if u <= 0.0 else th


_SIXTH = 1.0 / 6.0


@jit
def _flight_terms(t1, t, trk, zrk, vrk, g):
    """Exact time integrals of a ballistic bead (state trk, zrk, vrk) over [t1, t]:
    (int z dt, int E dt), E per unit mass u^2/2 + g z (constant in flight)."""
    b = t - trk
    if t1 == trk:
        # the usual case: the segment starts at the bead's last event (Horner form)
        iz = b * (zrk + b * (0.5 * vrk - g * _SIXTH * b))
    else:
        # (times 1/6, not / 6: a division was ~3% of a fluidized event)
        a = t1 - trk
        iz = zrk * (b - a) + 0.5 * vrk * (b * b - a * a) - g * (b * b * b - a * a * a) * _SIXTH
    ie = (0.5 * vrk * vrk + g * zrk) * (t - t1)
    return iz, ie


@jit
def _riding_terms(t1, t, A, w, g):
    """Exact time integrals of a bead riding the plate (z = A sin(w t)) over [t1, t]:
    (int z dt, int E dt, work done on it by the plate = its energy change)."""
    s1, c1 = plate_sincos(w * t1)
    s2, c2 = plate_sincos(w * t)
    iz = A * (c1 - c2) / w
    aw = A * w
    ie = 0.5 * aw * aw * (0.5 * (t - t1) + (s2 * c2 - s1 * c1) / (2 * w)) + g * iz
    e1 = 0.5 * (aw * c1) ** 2 + g * A * s1
    e2 = 0.5 * (aw * c2) ** 2 + g * A * s2
    return iz, ie, e2 - e1


@jit
def _flush_terms(t1, t, trk, zrk, vrk, on_plate, A, w, g):
    """Exact time integrals of one bead over [t1, t]: (int z dt, int E dt, plate work).

    ``on_plate``: the bead rides the plate (:func:`_riding_terms`); else it flies
    ballistically from its state (trk, zrk, vrk) (:func:`_flight_terms`, no work).
    """
    if on_plate:
        return _riding_terms(t1, t, A, w, g)
    iz, ie = _flight_terms(t1, t, trk, zrk, vrk, g)
    return iz, ie, 0.0


@jit
def _flush(k, t, tr, zr, vr, ti, nplate, prm, acc, n):
    """Accumulate bead k's time integrals from ti[k] (clipped to the window) to t."""
    t1 = ti[k]
    ti[k] = t
    t_avg = prm[P_TAVG]
    if t <= t_avg:
        return
    if t1 < t_avg:
        t1 = t_avg
    if t <= t1:
        return
    iz, ie, wi = _flush_terms(t1, t, tr[k], zr[k], vr[k], k < nplate, prm[P_A], prm[P_W], prm[P_G])
    acc[A_ZSUM] += iz
    acc[A_E] += ie
    acc[A_WIN] += wi
    if k == 0:
        acc[A_Z1] += iz
    if k == n - 1:
        acc[A_ZN] += iz


@jit
def _rise_bound(ts, u, aw, g):
    """Lower bound of the next plate contact of a bead rising at u > A w (= ``aw``) at ts from
    at or above the plate: the gap's slope is >= u - g h - A w, so it cannot close within
    2 (u - A w) / g -- no trigonometry."""
    return ts + 2.0 * (u - aw) / g


@jit
def _plate_search(t0, z0, v0, ts, A, w, g, tol_z, tol_t):
    """Plate contact of the parabola (t0, z0, v0) from ts: ``(t, lazy, iterations)``.

    Above the plate's highest level +A the gap cannot close before the parabola comes back
    down to +A (closed form).  Then that time is returned with ``lazy = 1``: the queue holds
    it as a lower bound, and the search (:func:`sim._roots.plate_root`, which would make the
    same jump) runs only if the bound comes up first -- most such searches are never needed,
    because the bead meets its neighbour before.  The lazy bound is the point plate_root's
    far-field jump lands on, so the root found later is bit-identical to an eager search.
    """
    if A > 0.0:
        dt = ts - t0
        if z0 + v0 * dt - 0.5 * g * dt * dt > A:
            tj = _descend_to(t0, z0, v0, g, A)
            if tj > ts:
                return tj, 1, 0
        # rising faster than the plate can move (A w): the gap, >= 0 now, cannot close
        # within 2 (u - A w) / g (its slope is >= u - g h - A w), a bound without trigonometry
        u = v0 - g * dt
        aw = A * w
        if u > aw:
            return _rise_bound(ts, u, aw, g), 1, 0
    th, it, found = plate_root_steps(t0, z0, v0, ts, A, w, g, tol_z, tol_t, PROBE_STEPS)
    return th, 0 if found else 1, it


@jit
def _slot_event(s, t, nplate, bond_s, left, tr_l, zr_l, vr_l, tr_s, zr_s, vr_s,
                A, w, g, gamma, margin, tol_z, tol_t):
    """Next event of slot s, searched from time t: ``(time, lazy, root iterations, root calls)``.

    Slot 0 is bead 0 against the plate (its take-off while beads rest on the plate); slot
    s >= 1 the contact of beads s-1 (state ``*_l``) and s (state ``*_s``).  ``left``: bead 0
    has just left the plate with the plate's velocity (take-off).
    """
    if s == 0:
        if nplate > 0:
            return takeoff_time(t, w, gamma, margin), 0, 0, 0
        ts = t
        if left:
            # left the plate with its velocity (take-off): no contact before the window ends
            ts = window_end(t, w, gamma)
        th, lz, it = _plate_search(tr_s, zr_s, vr_s, ts, A, w, g, tol_z, tol_t)
        return th, lz, it, 1 if it > 0 else 0
    if bond_s != 0:
        return INF, 0, 0, 0
    if s == nplate:
        # bead s above the cluster riding the plate: a plate contact
        th, lz, it = _plate_search(tr_s, zr_s, vr_s, t, A, w, g, tol_z, tol_t)
        return th, lz, it, 1 if it > 0 else 0
    return _pair_time(t, tr_l, zr_l, vr_l, tr_s, zr_s, vr_s, g), 0, 0, 0


@jit
def _pair_collision(ul, uu, half_eps):
    """Eq. 4, two beads of equal mass: their velocities after (c.m. velocity kept, relative
    velocity reversed and scaled by eps; ``half_eps`` = eps / 2)."""
    vcm = 0.5 * (ul + uu)
    dv = ul - uu
    return vcm - half_eps * dv, vcm + half_eps * dv


@jit
def _plate_collision(u0, vp, epsp):
    """Eq. 5, a bead against the plate of infinite mass (velocity vp): the bead's velocity
    after and the work done by the plate (J/kg)."""
    new = vp + epsp * (vp - u0)
    return new, 0.5 * (new * new - u0 * u0)


@jit
def _record(coll, ist, t, s, dv):
    """Append one binary collision (t, contact, approach speed) to the collision log."""
    c = ist[I_C_COLL]
    if c < coll.shape[0]:
        coll[c, 0] = t
        coll[c, 1] = s
        coll[c, 2] = dv
        ist[I_C_COLL] = c + 1


@jit
def resolve(s_first, s_lo, s_hi, off, u, vp, eps, epsp, vc, method, cap, t, rec_coll, coll,
            ist, dvbuf, ibuf, qv, qi, tree_min):
    """Run the collision cascade on contacts s_lo..s_hi (bead velocities u[k - off]).

    ``s_first`` is the contact that started the event.  Returns ``(plate_work, n_binary,
    first_plate_dv)``; ``dvbuf[s - s_lo]`` holds the final dv of each contact.
    LRV: always collide the contact with the largest dv (ties: the lowest) until all
    dv <= vc.  Up to ``tree_min`` contacts, only contacts with dv > vc are candidates, kept
    in a list (``ibuf``): a step costs O(number of wave fronts).  Larger contact sets keep
    every dv in a max-tournament tree (``qv`` values, ``qi`` contact indices, leaves from
    ``L`` = the power of 2 >= m; ties go to the lower contact): a step costs O(log m),
    whatever the number of fronts.  Both pick the same collision at every step.
    ICW: sweep outward from s_first (up, then down), colliding every contact with dv > vc,
    until a sweep collides nothing.
    A cascade that reaches ``cap`` binary collisions is ended inelastically: every contact
    gets dv = 0 and the caller merges the whole contact set (momentum conserved; counted in
    ist[I_LRV_CAPPED]).  This bounds the cost of inelastic collapse in large clusters.
    Contact s has dv = (vp if s == 0 else u[s - 1 - off]) - u[s - off]; a binary collision
    at s uses the collision matrices (Eqs. 4, 5).  Written out inline (no array-taking
    helper calls in the loop, see the performance note above).
    """
    m = s_hi - s_lo + 1
    # ibuf[0:m] = candidate flags, ibuf[m:2m] = candidate list
    nc = 0
    for i in range(m):
        s = s_lo + i
        d = (vp if s == 0 else u[s - 1 - off]) - u[s - off]
        dvbuf[i] = d
        ibuf[i] = 0
        if d > vc:
            ibuf[m + nc] = i
            ibuf[i] = 1
            nc += 1
    work = 0.0
    nb = 0
    first_plate = -1.0
    half_eps = 0.5 * eps
    if method == 0:
        use_tree = m > tree_min
        L = 1
        if use_tree:
            while L < m:
                L <<= 1
            for i in range(L):
                qv[L + i] = dvbuf[i] if i < m else -INF
                qi[L + i] = i
            for i in range(L - 1, 0, -1):
                l = 2 * i
                if qv[l] >= qv[l + 1]:
                    qv[i] = qv[l]
                    qi[i] = qi[l]
                else:
                    qv[i] = qv[l + 1]
                    qi[i] = qi[l + 1]
        while nb < cap:
            # the contact with the largest approach speed (ties: the lowest)
            if use_tree:
                bv = qv[1]
                if not bv > vc:
                    break
                best = qi[1]
            else:
                best = -1
                bv = vc
                q = 0
                while q < nc:
                    i = ibuf[m + q]
                    d = dvbuf[i]
                    if d > vc:
                        if d > bv or (d == bv and i < best):
                            bv = d
                            best = i
                        q += 1
                    else:
                        ibuf[i] = 0
                        nc -= 1
                        ibuf[m + q] = ibuf[m + nc]
                if best < 0:
                    break
            s = s_lo + best
            if rec_coll != 0:
                _record(coll, ist, t, s, bv)
            if s == 0:
                if first_plate < 0.0:
                    first_plate = bv
                u[0 - off], wk = _plate_collision(u[0 - off], vp, epsp)
                work += wk
            else:
                lo = s - 1 - off
                u[lo], u[lo + 1] = _pair_collision(u[lo], u[lo + 1], half_eps)
            nb += 1
            # the approach speeds of the contact and its two neighbours changed
            i0 = best - 1 if best > 0 else 0
            i1 = best + 1 if best + 1 < m else m - 1
            for i in range(i0, i1 + 1):
                s = s_lo + i
                d = (vp if s == 0 else u[s - 1 - off]) - u[s - off]
                dvbuf[i] = d
                if use_tree:
                    qv[L + i] = d
                elif d > vc and ibuf[i] == 0:
                    ibuf[i] = 1
                    ibuf[m + nc] = i
                    nc += 1
            if use_tree:
                lo = (L + i0) >> 1
                hi = (L + i1) >> 1
                while lo >= 1:
                    for i in range(lo, hi + 1):
                        l = 2 * i
                        if qv[l] >= qv[l + 1]:
                            qv[i] = qv[l]
                            qi[i] = qi[l]
                        else:
                            qv[i] = qv[l + 1]
                            qi[i] = qi[l + 1]
                    lo >>= 1
                    hi >>= 1
    else:
        changed = True
        while changed and nb < cap:
            changed = False
            for direction in range(2):
                if direction == 0:
                    start = s_first
                    stop = s_hi + 1
                    step = 1
                else:
                    start = s_first - 1
                    stop = s_lo - 1
                    step = -1
                for s in range(start, stop, step):
                    d = (vp if s == 0 else u[s - 1 - off]) - u[s - off]
                    if d > vc:
                        if rec_coll != 0:
                            _record(coll, ist, t, s, d)
                        if s == 0:
                            if first_plate < 0.0:
                                first_plate = d
                            u[0 - off], wk = _plate_collision(u[0 - off], vp, epsp)
                            work += wk
                        else:
                            lo = s - 1 - off
                            u[lo], u[lo + 1] = _pair_collision(u[lo], u[lo + 1], half_eps)
                        nb += 1
                        changed = True
        for i in range(m):
            s = s_lo + i
            dvbuf[i] = (vp if s == 0 else u[s - 1 - off]) - u[s - off]
    if nb >= cap:
        # end the cascade inelastically: every contact of the set closes, so the caller merges
        # the whole set into one object (on the plate if the plate is in it).  Each capped
        # cascade therefore removes objects, and a chain of zero-time events cannot go on
        # for ever.
        ist[I_LRV_CAPPED] += 1
        for i in range(m):
            dvbuf[i] = 0.0
    return work, nb, first_plate


@jit
def _sample(ts, tr, zr, vr, nplate, prm, opt, ist, acc, prof_n, prof_v2, cm, n):
    """Take one sample of all beads at time ts (profiles, c.m. sample)."""
    A = prm[P_A]
    w = prm[P_W]
    g = prm[P_G]
    d = prm[P_D]
    nb = opt[O_NBINS]
    zmin = prm[P_ZMIN]
    dz = prm[P_DZ]
    sp, cp = plate_sincos(w * ts)
    zp = A * sp
    vp = A * w * cp
    hsum = 0.0
    for k in range(n):
        if k < nplate:
            zk = zp
            vk = vp
        else:
            dt = ts - tr[k]
            zk = zr[k] + vr[k] * dt - 0.5 * g * dt * dt
            vk = vr[k] - g * dt
        zs = zk + (k + 0.5) * d
        hsum += zs
        if nb > 0:
            b = int(math.floor((zs - zmin) / dz))
            if 0 <= b < nb:
                prof_n[b] += 1.0
                prof_v2[b] += vk * vk
    if nb > 0:
        acc[A_PROF_N] += 1.0
    if opt[O_REC_CM] != 0:
        c = ist[I_C_CM]
        cm[c] = hsum / n
        ist[I_C_CM] = c + 1


@jit
def _frame(ts, tr, zr, vr, nplate, prm, ist, frames, n):
    A = prm[P_A]
    w = prm[P_W]
    g = prm[P_G]
    d = prm[P_D]
    c = ist[I_C_FRAME]
    zp = A * plate_sin(w * ts)
    frames[c, 0] = ts
    frames[c, 1] = zp
    for k in range(n):
        zk = zp if k < nplate else _ballistic(ts, tr[k], zr[k], vr[k], g)
        frames[c, 2 + k] = zk + (k + 0.5) * d
    ist[I_C_FRAME] = c + 1


@jit
def run_batch(tr, zr, vr, ti, bond, tree_t, lazy, tree, prm, opt, ist, acc, clock,
              ubuf, dvbuf, ibuf, qv, qi, coll, imp, dts, frames, cm, prof_n, prof_v2, max_events):
    """Advance the column until t_end, ``max_events`` events, ``opt[O_MAX_BINARY]`` binary
    collisions (the work of cascades: an event can hold 10^4 of them), or a full output buffer.

    Returns the status (ST_DONE, ST_BUDGET, ST_FULL); also stored in ist[I_STATUS].
    All arrays are modified in place; see the module docstring for their meaning.
    ``lazy[s] = 1``: slot s holds a lower bound of its plate contact, to be searched when
    it comes up (see :func:`_plate_search`); popping it is not an event.

    The event queue is a tournament tree: node i (1 = root) holds the winning slot
    ``tree[i]`` and its time ``tree_t[i]``; slot s is leaf ``leaf_base + s``, its time
    ``tree_t[leaf_base + s]``.  Storing the times in the nodes keeps an update a chain of
    compares on values already loaded (no load of slot times through the winners' indices).
    """
    n = tr.shape[0]
    leaf_base = tree.shape[0] // 2
    A = prm[P_A]
    w = prm[P_W]
    g = prm[P_G]
    eps = prm[P_EPS]
    epsp = prm[P_EPSP]
    vc = prm[P_VC]
    t_end = prm[P_TEND]
    t_avg = prm[P_TAVG]
    sdt = prm[P_SDT]
    fdt = prm[P_FDT]
    gamma = prm[P_GAMMA]
    margin = prm[P_MARGIN]
    tol_z = prm[P_TOLZ]
    tol_t = prm[P_TOLT]
    half_eps = 0.5 * eps
    Aw = A * w
    Aw2 = A * w * w
    method = opt[O_METHOD]
    cap = opt[O_LRV_CAP]
    rec_coll = opt[O_REC_COLL]
    rec_imp = opt[O_REC_IMP]
    rec_dt = opt[O_REC_DT]
    traj_ev = opt[O_TRAJ_EV]
    rec_cm = opt[O_REC_CM]
    fast = opt[O_GENERIC] == 0
    done = 0
    bin_stop = ist[I_BINARY] + opt[O_MAX_BINARY] if opt[O_MAX_BINARY] > 0 else 1 << 62
    while done < max_events and ist[I_BINARY] < bin_stop:
        # buffers must have room for one more event's output
        if rec_coll != 0 and ist[I_C_COLL] + cap + 1 > coll.shape[0]:
            ist[I_STATUS] = ST_FULL
            return ST_FULL
        if rec_imp != 0 and ist[I_C_IMP] + 1 > imp.shape[0]:
            ist[I_STATUS] = ST_FULL
            return ST_FULL
        if rec_dt != 0 and ist[I_C_DT] + 1 > dts.shape[0]:
            ist[I_STATUS] = ST_FULL
            return ST_FULL
        if traj_ev != 0 and ist[I_C_FRAME] + 1 > frames.shape[0]:
            ist[I_STATUS] = ST_FULL
            return ST_FULL
        j = tree[1]
        t = tree_t[1]
        t_stop = t if t < t_end else t_end
        nplate = ist[I_NPLATE]
        # samples and frames strictly before the event (state valid up to t)
        if sdt > 0.0:
            while clock[C_NEXT_S] <= t_stop:
                if rec_cm != 0 and ist[I_C_CM] + 1 > cm.shape[0]:
                    ist[I_STATUS] = ST_FULL
                    return ST_FULL
                ts = clock[C_NEXT_S]
                if ts >= t_avg:
                    _sample(ts, tr, zr, vr, nplate, prm, opt, ist, acc, prof_n, prof_v2, cm, n)
                clock[C_NEXT_S] = ts + sdt
        if fdt > 0.0:
            while clock[C_NEXT_F] <= t_stop:
                if ist[I_C_FRAME] + 1 > frames.shape[0]:
                    ist[I_STATUS] = ST_FULL
                    return ST_FULL
                _frame(clock[C_NEXT_F], tr, zr, vr, nplate, prm, ist, frames, n)
                clock[C_NEXT_F] += fdt
        if t > t_end:
            clock[C_NOW] = t_end
            ist[I_STATUS] = ST_DONE
            return ST_DONE
        if lazy[j] != 0:
            # a lower bound came up: search the plate contact from it (not an event)
            th, it = plate_root(tr[j], zr[j], vr[j], t, A, w, g, tol_z, tol_t)
            ist[I_ROOT_ITERS] += it
            ist[I_ROOT_CALLS] += 1
            lazy[j] = 0
            i = leaf_base + j
            tree_t[i] = th
            ct = th
            ci = j
            while i > 1:  # up the leaf's path, the winner carried in registers
                st = tree_t[i ^ 1]
                if (st < ct) if (i & 1) == 0 else (st <= ct):  # ties: the left child wins
                    ct = st
                    ci = tree[i ^ 1]
                i >>= 1
                tree_t[i] = ct
                tree[i] = ci
            continue
        if rec_dt != 0:
            c = ist[I_C_DT]
            dts[c] = t - clock[C_LAST_EV]
            ist[I_C_DT] = c + 1
        if t == clock[C_LAST_EV]:
            ist[I_ZERO_DT] += 1
        clock[C_LAST_EV] = t
        clock[C_NOW] = t
        ist[I_EVENTS] += 1
        done += 1
        takeoff = j == 0 and nplate > 0
        resched_lo = 0  # the contacts the loop below reschedules (s_a..s_b unless the
        resched_hi = -1  # two-bead path did it; then at most its plate contact)
        # ---- the beads a..b that take part in the event
        plate = takeoff or j == 0 or j - 1 < nplate
        zp = 0.0
        vp = 0.0
        if plate and A != 0.0:
            # the plate takes part (only then its state is needed: sin and cos cost ~40 ns)
            sp, cp = plate_sincos(w * t)
            zp = A * sp
            vp = A * w * cp
        zc = zp
        if takeoff:
            # the cluster resting on the plate leaves it
            a = 0
            b = nplate - 1
        else:
            # a collision at contact j: the objects that meet
            if plate:
                a = 0
            else:
                a = j - 1
                while a > 0 and bond[a] != 0:
                    a -= 1
                # the contact height: where the slower of the two objects is.  Its computed
                # height and that of the other differ by rounding (~ |u| ulp(t)); the faster
                # one is moved to it and its speed shifted to keep u^2/2 + g z (below).  A
                # bead near its apex (u ~ 0) has no kinetic energy to absorb such a shift,
                # so it must not be the one that moves (that lost ~1e-11 J/kg per event).
                # (both heights computed and one selected: which bead is slower is a coin toss
                # for the branch predictor)
                zl = _ballistic(t, tr[j - 1], zr[j - 1], vr[j - 1], g)
                zu = _ballistic(t, tr[j], zr[j], vr[j], g)
                slower_low = abs(vr[j - 1] - g * (t - tr[j - 1])) <= abs(vr[j] - g * (t - tr[j]))
                zc = zl if slower_low else zu
            b = j
            while b + 1 < n and bond[b + 1] != 0:
                b += 1
        # ---- their time integrals up to t
        if t > t_avg:
            for k in range(a, b + 1):
                t1 = ti[k]
                if t1 < t_avg:
                    t1 = t_avg
                if t > t1:
                    # (the flight's terms inline; the riding ones, with trigonometry, a call)
                    if k < nplate:
                        iz, ie, wi = _riding_terms(t1, t, A, w, g)
                        acc[A_WIN] += wi
                    else:
                        iz, ie = _flight_terms(t1, t, tr[k], zr[k], vr[k], g)
                    acc[A_ZSUM] += iz
                    acc[A_E] += ie
                    # (added as 0 for the other beads: no branch on which bead this is)
                    acc[A_Z1] += iz if k == 0 else 0.0
                    acc[A_ZN] += iz if k == n - 1 else 0.0
        for k in range(a, b + 1):
            ti[k] = t
        if fast and not plate and a == j - 1 and b == j:
            # ---- two lone beads meet (most events of a fluidized column): the generic code
            # below written out for this case, same arithmetic, same results (tested)
            k = j - 1
            ul = _contact_speed(vr[k] - g * (t - tr[k]), vr[k], zr[k], zc, g)
            uu = _contact_speed(vr[j] - g * (t - tr[j]), vr[j], zr[j], zc, g)
            ke0 = 0.5 * ul * ul + 0.5 * uu * uu
            d = ul - uu
            if d > vc:
                if rec_coll != 0:
                    c = ist[I_C_COLL]
                    coll[c, 0] = t
                    coll[c, 1] = j
                    coll[c, 2] = d
                    ist[I_C_COLL] = c + 1
                ul, uu = _pair_collision(ul, uu, half_eps)
                d = ul - uu
                ist[I_BINARY] += 1
                if ist[I_MAX_CASCADE] < 1:
                    ist[I_MAX_CASCADE] = 1
            ist[I_BB_COLL] += 1
            if vc > 0.0 and d <= vc and d >= -vc:
                bond[j] = 1
                ist[I_MERGES] += 1
                ul = (ul + uu) / 2
                uu = ul
            else:
                bond[j] = 0
            if t >= t_avg:
                acc[A_WDISS] += 0.0 - ((0.5 * ul * ul + 0.5 * uu * uu) - ke0)
            tr[k] = t
            zr[k] = zc
            vr[k] = ul
            tr[j] = t
            zr[j] = zc
            vr[j] = uu
            new_nplate = nplate
            left = False
            s_a = k
            s_b = j + 1 if j + 1 < n else n - 1
            # reschedule written out (the loop below, for this case): contact j itself has both
            # beads at zc with separating (d < 0) or bonded velocities -- _pair_time would return
            # inf, so it is not computed; the contacts above and below
            if j + 1 < n:
                th = INF
                if bond[j + 1] == 0:
                    th = _pair_time(t, tr[j], zr[j], vr[j], tr[j + 1], zr[j + 1], vr[j + 1], g)
                tree_t[leaf_base + j + 1] = th
                lazy[j + 1] = 0
            tree_t[leaf_base + j] = INF
            lazy[j] = 0
            if k != 0 and k != nplate:
                th = INF
                if bond[k] == 0:
                    th = _pair_time(t, tr[k - 1], zr[k - 1], vr[k - 1], tr[k], zr[k], vr[k], g)
                tree_t[leaf_base + k] = th
                lazy[k] = 0
            else:
                resched_lo = k  # a plate contact: the loop below
                resched_hi = k
        elif takeoff:
            for k in range(nplate):
                tr[k] = t
                zr[k] = zp
                vr[k] = vp
            bond[0] = 0
            new_nplate = 0
            ist[I_NPLATE] = 0
            ist[I_TAKEOFF] += 1
            left = True
            s_a = 0
            s_b = nplate if nplate < n else n - 1
            resched_lo = s_a
            resched_hi = s_b
        else:
            ke0 = 0.0
            for k in range(a, b + 1):
                if k < nplate:
                    uk = vp
                else:
                    # put at the contact height zc, energy kept (see _contact_speed)
                    uk = _contact_speed(vr[k] - g * (t - tr[k]), vr[k], zr[k], zc, g)
                ubuf[k - a] = uk
                ke0 += 0.5 * uk * uk
            s_lo = 0 if plate else a + 1
            if s_lo == b:
                # one contact (a bead meets a bead, or a lone bead the plate): one binary
                # collision at most, written out (same arithmetic as resolve)
                if plate:
                    d = vp - ubuf[0]
                else:
                    d = ubuf[0] - ubuf[1]
                nbin = 0
                fp_dv = -1.0
                work = 0.0
                if d > vc:
                    if rec_coll != 0:
                        c = ist[I_C_COLL]
                        coll[c, 0] = t
                        coll[c, 1] = b
                        coll[c, 2] = d
                        ist[I_C_COLL] = c + 1
                    if plate:
                        fp_dv = d
                        ubuf[0], work = _plate_collision(ubuf[0], vp, epsp)
                        d = vp - ubuf[0]
                    else:
                        ubuf[0], ubuf[1] = _pair_collision(ubuf[0], ubuf[1], half_eps)
                        d = ubuf[0] - ubuf[1]
                    nbin = 1
                dvbuf[0] = d
            else:
                work, nbin, fp_dv = resolve(j, s_lo, b, a, ubuf, vp, eps, epsp, vc, method, cap,
                                            t, rec_coll, coll, ist, dvbuf, ibuf, qv, qi,
                                            LRV_TREE_MIN)
            ist[I_BINARY] += nbin
            if nbin > ist[I_MAX_CASCADE]:
                ist[I_MAX_CASCADE] = nbin
            if j == 0:
                ist[I_PLATE_COLL] += 1
                if rec_imp != 0:
                    c = ist[I_C_IMP]
                    imp[c, 0] = t
                    imp[c, 1] = fp_dv if fp_dv >= 0.0 else vp - ubuf[0]
                    ist[I_C_IMP] = c + 1
            else:
                ist[I_BB_COLL] += 1
            # close contacts with |dv| <= vc, open the others
            for s in range(s_lo, b + 1):
                dvs = dvbuf[s - s_lo]
                newb = 1 if (dvs <= vc and dvs >= -vc) else 0
                if newb != 0 and bond[s] == 0 and vc > 0.0:
                    ist[I_MERGES] += 1
                bond[s] = newb if vc > 0.0 else 0
            # merged groups take a common velocity (momentum conserved), or the plate's
            new_nplate = nplate
            if plate:
                new_nplate = 0
            k0 = a
            while k0 <= b:
                k1 = k0
                while k1 + 1 <= b and bond[k1 + 1] != 0:
                    k1 += 1
                if plate and k0 == 0 and bond[0] != 0:
                    for k in range(0, k1 + 1):
                        uk = ubuf[k - a]
                        work += 0.5 * (vp * vp - uk * uk)
                        ubuf[k - a] = vp
                    if can_rest(t, w, gamma, margin):
                        new_nplate = k1 + 1
                    else:
                        bond[0] = 0  # in the take-off window: leaves with the plate's velocity
                elif k1 > k0:
                    mv = 0.0
                    for k in range(k0, k1 + 1):
                        mv += ubuf[k - a]
                    mv /= (k1 - k0 + 1)
                    for k in range(k0, k1 + 1):
                        ubuf[k - a] = mv
                k0 = k1 + 1
            ke1 = 0.0
            for k in range(a, b + 1):
                tr[k] = t
                zr[k] = zc
                vr[k] = ubuf[k - a]
                ke1 += 0.5 * ubuf[k - a] * ubuf[k - a]
            if t >= t_avg:
                acc[A_WIN] += work
                acc[A_WDISS] += work - (ke1 - ke0)
            ist[I_NPLATE] = new_nplate
            # bead 0 left the plate with the plate's velocity (landed in the take-off window)
            left = plate and new_nplate == 0 and zr[0] == zp and vr[0] == vp
            s_a = a
            s_b = b + 1 if b + 1 < n else n - 1
            resched_lo = s_a
            resched_hi = s_b
        # ---- reschedule the contacts of the beads that changed
        for s in range(resched_lo, resched_hi + 1):
            if takeoff and 0 < s < s_b:
                continue  # inside the cluster that left: bonded, no event
            if s != 0 and s != new_nplate:
                # two ballistic beads (no plate search: the scalar helper, not _slot_event)
                th = INF
                if bond[s] == 0:
                    th = _pair_time(t, tr[s - 1], zr[s - 1], vr[s - 1], tr[s], zr[s], vr[s], g)
                tree_t[leaf_base + s] = th
                lazy[s] = 0
                continue
            if s == 0 and plate and new_nplate == 0 and not left and vr[0] > vp and A != 0.0:
                # bead 0 leaves the plate now, from the plate's height (zr[0] == zp): the gap
                # starts at 0 with slope vr[0] - vp, and its curvature is >= -(g + A w^2), so
                # it cannot close before 2 (vr[0] - vp) / (g + A w^2) -- a lower bound for the
                # queue without the search's first step (the plate's state is known here)
                th = t + 2.0 * (vr[0] - vp) / (g + Aw2)
                u0 = vr[0]
                if u0 > Aw:
                    # rising faster than the plate can move (as in _plate_search)
                    th2 = _rise_bound(t, u0, Aw, g)
                    th = th2 if th2 > th else th
                tree_t[leaf_base] = th
                lazy[0] = 1
                continue
            if s == 0:
                th, lz, it, nr = _slot_event(0, t, new_nplate, bond[0], left, 0.0, 0.0, 0.0,
                                             tr[0], zr[0], vr[0], A, w, g, gamma, margin,
                                             tol_z, tol_t)
            else:
                th, lz, it, nr = _slot_event(s, t, new_nplate, bond[s], False, tr[s - 1],
                                             zr[s - 1], vr[s - 1], tr[s], zr[s], vr[s], A, w, g,
                                             gamma, margin, tol_z, tol_t)
            ist[I_ROOT_ITERS] += it
            ist[I_ROOT_CALLS] += nr
            tree_t[leaf_base + s] = th
            lazy[s] = lz
        # replay the matches above the changed leaves: level by level while the changed
        # nodes are several, then up one path with the winner carried in registers (each
        # match loads only the untouched sibling: no store-to-load chain between levels)
        lo = (leaf_base + s_a) >> 1
        hi = (leaf_base + s_b) >> 1
        if s_b - s_a <= 2:
            # up to three adjacent leaves (every lone binary collision): at most two changed
            # nodes per level, so replay two per level up to the root -- node lo and lo + 1,
            # or lo again (replaying a node is harmless): a loop of fixed trip count and
            # branch-free matches, where the loop below exits after a data-dependent number
            # of levels (a mispredicted branch per event)
            while lo >= 1:
                l = 2 * lo
                tl = tree_t[l]
                tr_ = tree_t[l + 1]
                il = tree[l]
                ir = tree[l + 1]
                left_wins = tl <= tr_  # ties: the left child wins
                tree_t[lo] = tl if left_wins else tr_
                tree[lo] = il if left_wins else ir
                i2 = lo + 1 if lo < hi else lo
                l = 2 * i2
                tl = tree_t[l]
                tr_ = tree_t[l + 1]
                il = tree[l]
                ir = tree[l + 1]
                left_wins = tl <= tr_
                tree_t[i2] = tl if left_wins else tr_
                tree[i2] = il if left_wins else ir
                lo >>= 1
                hi >>= 1
        while lo < hi:
            for i in range(lo, hi + 1):
                l = 2 * i
                if tree_t[l] <= tree_t[l + 1]:
                    tree[i] = tree[l]
                    tree_t[i] = tree_t[l]
                else:
                    tree[i] = tree[l + 1]
                    tree_t[i] = tree_t[l + 1]
            lo >>= 1
            hi >>= 1
        if lo >= 1:
            l = 2 * lo
            if tree_t[l] <= tree_t[l + 1]:
                ct = tree_t[l]
                ci = tree[l]
            else:
                ct = tree_t[l + 1]
                ci = tree[l + 1]
            i = lo
            tree_t[i] = ct
            tree[i] = ci
            while i > 1:
                st = tree_t[i ^ 1]
                if (st < ct) if (i & 1) == 0 else (st <= ct):  # ties: the left child wins
                    ct = st
                    ci = tree[i ^ 1]
                i >>= 1
                tree_t[i] = ct
                tree[i] = ci
        if traj_ev != 0:
            _frame(t, tr, zr, vr, ist[I_NPLATE], prm, ist, frames, n)
    ist[I_STATUS] = ST_BUDGET
    return ST_BUDGET


@jit
def finalize(t, tr, zr, vr, ti, ist, prm, acc):
    """Flush every bead's time integrals up to t (state unchanged)."""
    n = tr.shape[0]
    for k in range(n):
        _flush(k, t, tr, zr, vr, ti, ist[I_NPLATE], prm, acc, n)


@jit
def state_at(t, tr, zr, vr, nplate, prm, z_out, v_out):
    """Reduced positions and velocities of all beads at time t (for checks and snapshots)."""
    for k in range(tr.shape[0]):
        z_out[k] = _pos(k, t, tr, zr, vr, nplate, prm[P_A], prm[P_W], prm[P_G])
        v_out[k] = _vel(k, t, tr, vr, nplate, prm[P_A], prm[P_W], prm[P_G])


@jit
def energy_of_state(t, tr, zr, vr, nplate, prm):
    """E = sum_k (u_k^2/2 + g z_k) (J/kg) of the state at time t, from each bead's reference.

    A ballistic bead's energy is constant between events, so it is taken from its
    reference state (tr, zr, vr) without evaluating the flight at the absolute time t:
    free of the rounding ~ |u| ulp(t) g that a position computed at large t carries.
    """
    A = prm[P_A]
    w = prm[P_W]
    g = prm[P_G]
    e = 0.0
    for k in range(tr.shape[0]):
        if k < nplate:
            sp, cp = plate_sincos(w * t)
            vp = A * w * cp
            e += 0.5 * vp * vp + g * A * sp
        else:
            e += 0.5 * vr[k] * vr[k] + g * zr[k]
    return e


@jit
def init_slots(t, tr, zr, vr, bond, tree_t, lazy, tree, prm, ist):
    n = tr.shape[0]
    leaf_base = tree.shape[0] // 2
    nplate = ist[I_NPLATE]
    for s in range(n):
        lo = s - 1 if s > 0 else 0
        th, lz, it, nr = _slot_event(s, t, nplate, bond[s], False, tr[lo], zr[lo], vr[lo],
                                     tr[s], zr[s], vr[s], prm[P_A], prm[P_W], prm[P_G],
                                     prm[P_GAMMA], prm[P_MARGIN], prm[P_TOLZ], prm[P_TOLT])
        ist[I_ROOT_ITERS] += it
        ist[I_ROOT_CALLS] += nr
        tree_t[leaf_base + s] = th
        lazy[s] = lz
    for s in range(n, leaf_base):
        tree_t[leaf_base + s] = INF
        lazy[s] = 0
    tree_build(tree, tree_t, leaf_base)
