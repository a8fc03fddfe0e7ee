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
a tournament tree over the slots (O(log N) update, O(1) minimum).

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

from common.jit import jit
from sim._roots import can_rest, plate_root, takeoff_time, window_end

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
N_OPT = 8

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
N_IST = 17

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


@jit
def tree_update(tree, slot_t, leaf_base, s):
    """Set leaf s of the tournament tree and re-play the matches up to the root."""
    i = (leaf_base + s) >> 1
    while i >= 1:
        l = tree[2 * i]
        r = tree[2 * i + 1]
        tree[i] = l if slot_t[l] <= slot_t[r] else r
        i >>= 1


@jit
def tree_build(tree, slot_t, leaf_base, n):
    for s in range(leaf_base):
        tree[leaf_base + s] = s if s < n else n  # index n = sentinel slot with time inf
    for i in range(leaf_base - 1, 0, -1):
        l = tree[2 * i]
        r = tree[2 * i + 1]
        tree[i] = l if slot_t[l] <= slot_t[r] else r


@jit
def _pos(k, t, tr, zr, vr, nplate, A, w, g):
    if k < nplate:
        return A * math.sin(w * t)
    d = t - tr[k]
    return zr[k] + vr[k] * d - 0.5 * g * d * d


@jit
def _vel(k, t, tr, vr, nplate, A, w, g):
    if k < nplate:
        return A * w * math.cos(w * t)
    return vr[k] - g * (t - tr[k])


@jit
def slot_time(s, t, tr, zr, vr, bond, nplate, prm, ist):
    """Next event time of slot s, searched from time t."""
    A = prm[P_A]
    w = prm[P_W]
    g = prm[P_G]
    if s == 0:
        if nplate > 0:
            return takeoff_time(t, w, prm[P_GAMMA], prm[P_MARGIN])
        ts = t
        if tr[0] == t and vr[0] == A * w * math.cos(w * t) and zr[0] == A * math.sin(w * t):
            # left the plate with its velocity (take-off): no contact before the window ends
            ts = window_end(t, w, prm[P_GAMMA])
        th, it = plate_root(tr[0], zr[0], vr[0], ts, A, w, g, prm[P_TOLZ], prm[P_TOLT])
        ist[I_ROOT_ITERS] += it
        ist[I_ROOT_CALLS] += 1
        return th
    if bond[s] != 0:
        return INF
    if s == nplate:
        th, it = plate_root(tr[s], zr[s], vr[s], t, A, w, g, prm[P_TOLZ], prm[P_TOLT])
        ist[I_ROOT_ITERS] += it
        ist[I_ROOT_CALLS] += 1
        return th
    # both ballistic under the same gravity: the gap closes linearly
    gap = _pos(s, t, tr, zr, vr, nplate, A, w, g) - _pos(s - 1, t, tr, zr, vr, nplate, A, w, g)
    u = _vel(s - 1, t, tr, vr, nplate, A, w, g) - _vel(s, t, tr, vr, nplate, A, w, g)
    if u <= 0.0:
        return INF
    if gap <= 0.0:
        return t
    return t + gap / u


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
    g = prm[P_G]
    if k < nplate:
        A = prm[P_A]
        w = prm[P_W]
        c1 = math.cos(w * t1)
        c2 = math.cos(w * t)
        iz = A * (c1 - c2) / w
        aw = A * w
        ie = 0.5 * aw * aw * (0.5 * (t - t1) + (math.sin(2 * w * t) - math.sin(2 * w * t1)) / (4 * w)) \
            + g * iz
        # work done by the plate on a bead riding on it: its energy change over [t1, t]
        e1 = 0.5 * (aw * c1) ** 2 + g * A * math.sin(w * t1)
        e2 = 0.5 * (aw * c2) ** 2 + g * A * math.sin(w * t)
        acc[A_WIN] += e2 - e1
    else:
        a = t1 - tr[k]
        b = t - tr[k]
        z0 = zr[k]
        v0 = vr[k]
        iz = z0 * (b - a) + 0.5 * v0 * (b * b - a * a) - g * (b * b * b - a * a * a) / 6.0
        ie = (0.5 * v0 * v0 + g * z0) * (t - t1)
    acc[A_ZSUM] += iz
    acc[A_E] += ie
    if k == 0:
        acc[A_Z1] += iz
    if k == n - 1:
        acc[A_ZN] += iz


@jit
def _binary(s, u, off, vp, eps, epsp):
    """Collide contact s (u holds velocities of beads off..): returns the plate work (J/kg)."""
    if s == 0:
        u0 = u[0 - off]
        new = vp + epsp * (vp - u0)
        u[0 - off] = new
        return 0.5 * (new * new - u0 * u0)
    lo = s - 1 - off
    ul = u[lo]
    uu = u[lo + 1]
    vcm = 0.5 * (ul + uu)
    dv = ul - uu
    u[lo] = vcm - 0.5 * eps * dv
    u[lo + 1] = vcm + 0.5 * eps * dv
    return 0.0


@jit
def _dv(s, u, off, vp):
    if s == 0:
        return vp - u[0 - off]
    return u[s - 1 - off] - u[s - off]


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
            ist, dvbuf, ibuf):
    """Run the collision cascade on contacts s_lo..s_hi (bead velocities u[k - off]).

    ``s_first`` is the contact that started the event.  Returns ``(plate_work, n_binary,
    first_plate_dv)``; ``dvbuf[s - s_lo]`` holds the final dv of each contact.
    LRV: always collide the contact with the largest dv (ties: the lowest) until all
    dv <= vc.  Only contacts with dv > vc are candidates, kept in a list (``ibuf``), so a
    step costs O(number of wave fronts), not O(cluster size).
    ICW: sweep outward from s_first (up, then down), colliding every contact with dv > vc,
    until a sweep collides nothing.
    A cascade that reaches ``cap`` binary collisions is ended inelastically: every contact
    gets dv = 0 and the caller merges the whole contact set (momentum conserved; counted in
    ist[I_LRV_CAPPED]).  This bounds the cost of inelastic collapse in large clusters.
    """
    m = s_hi - s_lo + 1
    flag = ibuf[:m]
    cand = ibuf[m:2 * m]
    nc = 0
    for i in range(m):
        d = _dv(s_lo + i, u, off, vp)
        dvbuf[i] = d
        flag[i] = 0
        if d > vc:
            cand[nc] = i
            flag[i] = 1
            nc += 1
    work = 0.0
    nb = 0
    first_plate = -1.0
    if method == 0:
        while nb < cap:
            best = -1
            bv = vc
            q = 0
            while q < nc:
                i = cand[q]
                d = dvbuf[i]
                if d > vc:
                    if d > bv or (d == bv and i < best):
                        bv = d
                        best = i
                    q += 1
                else:
                    flag[i] = 0
                    nc -= 1
                    cand[q] = cand[nc]
            if best < 0:
                break
            s = s_lo + best
            if s == 0 and first_plate < 0.0:
                first_plate = bv
            if rec_coll != 0:
                _record(coll, ist, t, s, bv)
            work += _binary(s, u, off, vp, eps, epsp)
            nb += 1
            for i in range(max(best - 1, 0), min(best + 2, m)):
                d = _dv(s_lo + i, u, off, vp)
                dvbuf[i] = d
                if d > vc and flag[i] == 0:
                    flag[i] = 1
                    cand[nc] = i
                    nc += 1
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
                    d = _dv(s, u, off, vp)
                    if d > vc:
                        if s == 0 and first_plate < 0.0:
                            first_plate = d
                        if rec_coll != 0:
                            _record(coll, ist, t, s, d)
                        work += _binary(s, u, off, vp, eps, epsp)
                        nb += 1
                        changed = True
        for i in range(m):
            dvbuf[i] = _dv(s_lo + i, u, off, vp)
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
    hsum = 0.0
    for k in range(n):
        zs = _pos(k, ts, tr, zr, vr, nplate, A, w, g) + (k + 0.5) * d
        hsum += zs
        if nb > 0:
            v = _vel(k, ts, tr, vr, nplate, A, w, g)
            b = int(math.floor((zs - zmin) / dz))
            if 0 <= b < nb:
                prof_n[b] += 1.0
                prof_v2[b] += v * v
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
    frames[c, 0] = ts
    frames[c, 1] = A * math.sin(w * ts)
    for k in range(n):
        frames[c, 2 + k] = _pos(k, ts, tr, zr, vr, nplate, A, w, g) + (k + 0.5) * d
    ist[I_C_FRAME] = c + 1


@jit
def run_batch(tr, zr, vr, ti, bond, slot_t, tree, prm, opt, ist, acc, clock,
              ubuf, dvbuf, ibuf, coll, imp, dts, frames, cm, prof_n, prof_v2, max_events):
    """Advance the column until t_end, ``max_events`` events, or a full output buffer.

    Returns the status (ST_DONE, ST_BUDGET, ST_FULL); also stored in ist[I_STATUS].
    All arrays are modified in place; see the module docstring for their meaning.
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
    method = opt[O_METHOD]
    cap = opt[O_LRV_CAP]
    rec_coll = opt[O_REC_COLL]
    rec_imp = opt[O_REC_IMP]
    rec_dt = opt[O_REC_DT]
    traj_ev = opt[O_TRAJ_EV]
    rec_cm = opt[O_REC_CM]
    done = 0
    while done < max_events:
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
        t = slot_t[j]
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
        zp = A * math.sin(w * t)
        vp = A * w * math.cos(w * t)
        if j == 0 and nplate > 0:
            # ---- take-off of the cluster resting on the plate
            for k in range(nplate):
                _flush(k, t, tr, zr, vr, ti, nplate, prm, acc, n)
                tr[k] = t
                zr[k] = zp
                vr[k] = vp
            top = nplate
            bond[0] = 0
            ist[I_NPLATE] = 0
            ist[I_TAKEOFF] += 1
            slot_t[0] = slot_time(0, t, tr, zr, vr, bond, 0, prm, ist)
            tree_update(tree, slot_t, leaf_base, 0)
            if top < n:
                slot_t[top] = slot_time(top, t, tr, zr, vr, bond, 0, prm, ist)
                tree_update(tree, slot_t, leaf_base, top)
        else:
            # ---- a collision at contact j: find the objects that meet
            plate = False
            if j == 0:
                a = 0
                plate = True
                zc = zp
            else:
                if j - 1 < nplate:
                    a = 0
                    plate = True
                    zc = zp
                else:
                    a = j - 1
                    while a > 0 and bond[a] != 0:
                        a -= 1
                    zc = 0.5 * (_pos(j - 1, t, tr, zr, vr, nplate, A, w, g)
                                + _pos(j, t, tr, zr, vr, nplate, A, w, g))
            b = j
            while b + 1 < n and bond[b + 1] != 0:
                b += 1
            ke0 = 0.0
            for k in range(a, b + 1):
                _flush(k, t, tr, zr, vr, ti, nplate, prm, acc, n)
                uk = _vel(k, t, tr, vr, nplate, A, w, g)
                if k >= nplate and uk != 0.0:
                    # the bead is put exactly at the contact height zc; its computed height
                    # differs by rounding (~ |u| ulp(t)).  Shift its speed so that
                    # u^2/2 + g z is unchanged: no energy drift from rounding of event times.
                    dz = zc - _pos(k, t, tr, zr, vr, nplate, A, w, g)
                    q = uk * uk - 2.0 * g * dz
                    if q > 0.0:
                        uk = math.sqrt(q) if uk > 0.0 else -math.sqrt(q)
                ubuf[k - a] = uk
                ke0 += 0.5 * uk * uk
            s_lo = 0 if plate else a + 1
            work, nbin, fp_dv = resolve(j, s_lo, b, a, ubuf, vp, eps, epsp, vc, method, cap, t,
                                        rec_coll, coll, ist, dvbuf, ibuf)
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
                    if can_rest(t, w, prm[P_GAMMA], prm[P_MARGIN]):
                        new_nplate = k1 + 1
                    else:
                        bond[0] = 0  # in the take-off window: leaves with the plate's velocity
                elif k1 > k0:
                    m = 0.0
                    for k in range(k0, k1 + 1):
                        m += ubuf[k - a]
                    m /= (k1 - k0 + 1)
                    for k in range(k0, k1 + 1):
                        ubuf[k - a] = m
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
            hi = b + 1 if b + 1 < n else n - 1
            for s in range(a, hi + 1):
                slot_t[s] = slot_time(s, t, tr, zr, vr, bond, new_nplate, prm, ist)
                tree_update(tree, slot_t, leaf_base, s)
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
def init_slots(t, tr, zr, vr, bond, slot_t, tree, prm, ist):
    n = tr.shape[0]
    leaf_base = tree.shape[0] // 2
    for s in range(n):
        slot_t[s] = slot_time(s, t, tr, zr, vr, bond, ist[I_NPLATE], prm, ist)
    for s in range(n, slot_t.shape[0]):
        slot_t[s] = INF
    tree_build(tree, slot_t, leaf_base, n)
