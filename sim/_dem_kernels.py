"""The soft-sphere reference column: nopython time-stepping kernel and its Python reference.

This is the jitted main body of :func:`beadcol.sim.dem.simulate_dem`; nothing here
validates, draws random numbers, logs or does I/O.  The Python layer allocates every array
and calls :func:`run_steps` in batches (progress bar, Ctrl-C between batches); where a run
splits into batches does not change its result (the state, including the accelerations the
next half-kick uses, lives in the arrays).

Model (per unit bead mass; heights z_k of the bead centres above the plate's mean surface,
bead k = 0..N-1 from the bottom; plate surface z_p = A sin(w t), v_p = A w cos(w t)):

* gravity -g on every bead;
* bead k and k+1 overlap by x = d - (z_{k+1} - z_k); while x > 0 a force
  f = k_bb x + c_bb dx/dt pushes them apart (+f on k+1, -f on k);
* bead 0 and the plate overlap by x = z_p + d/2 - z_0; while x > 0, +f with
  f = k_bp x + c_bp dx/dt on bead 0 (the plate's mass is infinite);
* the groove's walls: -a_w s(u) - gamma_w u with u the bead's velocity relative to the walls
  (the plate's, or 0 for walls at rest) and s(u) = clip(u / v_reg, -1, 1), a Coulomb force
  regularised below v_reg.

Integration: velocity Verlet, the velocity-dependent forces evaluated with the half-step
velocity (v_half = v + a dt/2; z += v_half dt; a = a(z, v_half, t + dt); v = v_half + a dt/2).
"""
from __future__ import annotations

import math

import numpy as np

from beadcol.common.jit import jit

# prm: float parameters
P_A, P_W, P_G, P_D, P_KBB, P_CBB, P_KBP, P_CBP, P_AW, P_GW, P_VREG, P_WALLS, P_DT, \
    P_T0, P_TAVG, P_FT0, P_FDT = range(17)
N_PRM = 17
# ist: integer state
I_STEP, I_FRAMES, I_CONTACTS, I_CONTACTS_SEEN = range(4)
N_IST = 4
# acc: accumulators
A_ZSUM, A_TSUM = range(2)
N_ACC = 2

SUBSTEPS = 32
"""Sub-steps of a step in which a contact opens or closes (see :func:`run_steps`)."""


@jit
def accelerations(z, v, t, prm, a):
    """Accelerations (m/s^2) of the beads at heights ``z`` (m), velocities ``v`` (m/s), time t (s).

    Fills ``a`` (shape (N,)).  The main body of the force law of :func:`run_steps`.
    """
    amp = prm[P_A]
    w = prm[P_W]
    _accel(z, v, amp * math.sin(w * t), amp * w * math.cos(w * t), prm, a)


@jit
def _accel(z, v, zp, vp, prm, a):
    """:func:`accelerations` with the plate's height zp (m) and velocity vp (m/s) given."""
    n = z.shape[0]
    g = prm[P_G]
    d = prm[P_D]
    aw = prm[P_AW]
    gw = prm[P_GW]
    vreg = prm[P_VREG]
    vwall = vp if prm[P_WALLS] != 0.0 else 0.0
    for k in range(n):
        u = v[k] - vwall
        ak = -g - gw * u
        if aw > 0.0:
            s = u / vreg
            if s > 1.0:
                s = 1.0
            elif s < -1.0:
                s = -1.0
            ak -= aw * s
        a[k] = ak
    if n == 0:
        return
    x = zp + 0.5 * d - z[0]
    if x > 0.0:
        a[0] += prm[P_KBP] * x + prm[P_CBP] * (vp - v[0])
    kbb = prm[P_KBB]
    cbb = prm[P_CBB]
    for k in range(n - 1):
        x = d - (z[k + 1] - z[k])
        if x > 0.0:
            f = kbb * x + cbb * (v[k] - v[k + 1])
            a[k] -= f
            a[k + 1] += f


@jit
def _overlaps_sign(z, zp, prm, out):
    """out[0] = 1 if bead 0 overlaps the plate (at height zp, m), out[k] = 1 if beads k-1, k do."""
    n = z.shape[0]
    d = prm[P_D]
    out[0] = 1 if zp + 0.5 * d - z[0] > 0.0 else 0
    for k in range(1, n):
        out[k] = 1 if d - (z[k] - z[k - 1]) > 0.0 else 0


@jit
def _verlet(z, v, a, zp1, vp1, h, prm):
    """One velocity-Verlet step of length h (state in place) to the time at which the plate
    is at height zp1 (m) with velocity vp1 (m/s)."""
    n = z.shape[0]
    for k in range(n):
        v[k] += 0.5 * h * a[k]
        z[k] += h * v[k]
    _accel(z, v, zp1, vp1, prm, a)
    for k in range(n):
        v[k] += 0.5 * h * a[k]


@jit
def run_steps(z, v, a, scratch, flags, prm, ist, acc, frames, contacts, n_steps):
    """Advance the column by ``n_steps`` time steps (the main body of ``simulate_dem``).

    State: ``z``, ``v``, ``a`` (shape (N,), updated in place; ``a`` must hold the
    accelerations of the current state as the previous step left them); ``ist[I_STEP]``
    counts steps from time prm[P_T0] (t = T0 + step dt).  ``scratch`` (shape (3, N)) and
    ``flags`` (shape (2, N), int64) are work space.

    A step in which any contact opens or closes is redone as SUBSTEPS steps of dt/SUBSTEPS:
    the dashpot's force jumps at those instants, and a whole step would misplace its impulse
    by up to ~c v dt/2 (an error ~|ln e| / steps_per_contact in the restitution).

    Outputs: ``frames`` (shape (F, N + 2): t_s, plate_z_m, z_1..z_N, linearly interpolated
    at the frame times FT0 + j FDT; ``ist[I_FRAMES]`` rows filled, recording stops when full);
    ``contacts`` (shape (C, 3): t_s, +1 contact start / -1 end, velocity of bead 0 relative to
    the plate at the step's start (start) or end (end); times interpolated linearly in the
    overlap); ``acc[A_ZSUM]`` the integral of the mean height over time after TAVG, and
    ``acc[A_TSUM]`` the time it covers.
    """
    n = z.shape[0]
    dt = prm[P_DT]
    t0 = prm[P_T0]
    amp = prm[P_A]
    w = prm[P_W]
    d = prm[P_D]
    tavg = prm[P_TAVG]
    fdt = prm[P_FDT]
    nf_cap = frames.shape[0]
    nc_cap = contacts.shape[0]
    zold = scratch[0]
    vold = scratch[1]
    aold = scratch[2]
    f0 = flags[0]
    f1 = flags[1]
    for _ in range(n_steps):
        step = ist[I_STEP]
        t = t0 + step * dt
        t1 = t0 + (step + 1) * dt
        zp0 = amp * math.sin(w * t)
        vp0 = amp * w * math.cos(w * t)
        zp1 = amp * math.sin(w * t1)
        vp1 = amp * w * math.cos(w * t1)
        x0 = zp0 + 0.5 * d - z[0]
        vrel0 = v[0] - vp0
        for k in range(n):
            zold[k] = z[k]
            vold[k] = v[k]
            aold[k] = a[k]
        _overlaps_sign(z, zp0, prm, f0)
        _verlet(z, v, a, zp1, vp1, dt, prm)
        _overlaps_sign(z, zp1, prm, f1)
        changed = False
        for k in range(n):
            if f0[k] != f1[k]:
                changed = True
                break
        if changed:
            for k in range(n):
                z[k] = zold[k]
                v[k] = vold[k]
                a[k] = aold[k]
            h = dt / SUBSTEPS
            for j in range(SUBSTEPS):
                tj = t + (j + 1) * h
                _verlet(z, v, a, amp * math.sin(w * tj), amp * w * math.cos(w * tj), h, prm)
        ist[I_STEP] = step + 1
        # frames whose time falls in [t, t1)
        if fdt > 0.0:
            while ist[I_FRAMES] < nf_cap:
                tf = prm[P_FT0] + ist[I_FRAMES] * fdt
                if tf >= t1:
                    break
                if tf >= t:
                    jf = ist[I_FRAMES]
                    frac = (tf - t) / dt
                    frames[jf, 0] = tf
                    frames[jf, 1] = amp * math.sin(w * tf)
                    for k in range(n):
                        frames[jf, 2 + k] = zold[k] + frac * (z[k] - zold[k])
                ist[I_FRAMES] += 1
        if n > 0:
            x1 = zp1 + 0.5 * d - z[0]
            kind = 0.0
            vr = 0.0
            if x0 <= 0.0 and x1 > 0.0:
                kind = 1.0
                vr = vrel0
            elif x0 > 0.0 and x1 <= 0.0:
                kind = -1.0
                vr = v[0] - vp1
            if kind != 0.0:
                c = ist[I_CONTACTS]
                if c < nc_cap:
                    contacts[c, 0] = t + dt * x0 / (x0 - x1)
                    contacts[c, 1] = kind
                    contacts[c, 2] = vr
                    ist[I_CONTACTS] = c + 1
                ist[I_CONTACTS_SEEN] += 1
        if t >= tavg:
            s = 0.0
            for k in range(n):
                s += z[k]
            acc[A_ZSUM] += s / n * dt
            acc[A_TSUM] += dt


# ---- pure-Python reference (tests): the same model written out contact by contact

def accelerations_python(z, v, t, prm):
    """Pure-Python reference of :func:`accelerations`: a list of accelerations (m/s^2).

    Written from the model's statement (contact list, then forces), not from the kernel.
    """
    n = len(z)
    amp, w, g, d = prm[P_A], prm[P_W], prm[P_G], prm[P_D]
    plate_z, plate_v = amp * math.sin(w * t), amp * w * math.cos(w * t)
    wall_v = plate_v if prm[P_WALLS] else 0.0
    out = []
    for k in range(n):
        u = v[k] - wall_v
        coulomb = 0.0
        if prm[P_AW] > 0:
            coulomb = prm[P_AW] * max(-1.0, min(1.0, u / prm[P_VREG]))
        out.append(-g - coulomb - prm[P_GW] * u)
    # contacts: (lower, upper, overlap, overlap rate, stiffness, damping); lower -1 = plate
    contacts = []
    if n:
        contacts.append((-1, 0, plate_z + d / 2 - z[0], plate_v - v[0], prm[P_KBP], prm[P_CBP]))
    for k in range(n - 1):
        contacts.append((k, k + 1, d - (z[k + 1] - z[k]), v[k] - v[k + 1], prm[P_KBB], prm[P_CBB]))
    for lower, upper, x, xdot, stiff, damp in contacts:
        if x > 0:
            f = stiff * x + damp * xdot
            out[upper] += f
            if lower >= 0:
                out[lower] -= f
    return out


def step_python(z, v, a, t, prm):
    """One velocity-Verlet step of length prm[P_DT] from time t (s): new (z, v, a) lists."""
    dt = prm[P_DT]
    vh = [vk + 0.5 * dt * ak for vk, ak in zip(v, a)]
    zn = [zk + dt * vk for zk, vk in zip(z, vh)]
    an = accelerations_python(zn, vh, t + dt, prm)
    vn = [vk + 0.5 * dt * ak for vk, ak in zip(vh, an)]
    return zn, vn, an


def _touching_python(z, t, prm):
    d = prm[P_D]
    plate = prm[P_A] * math.sin(prm[P_W] * t) + d / 2 - z[0] > 0
    return [plate] + [d - (z[k] - z[k - 1]) > 0 for k in range(1, len(z))]


def run_steps_python(z, v, a, prm, ist, acc, frames, n_steps):
    """Pure-Python reference of :func:`run_steps` (frames and the h_cm integral; no contact log)."""
    dt, t0 = prm[P_DT], prm[P_T0]
    zl, vl, al = list(map(float, z)), list(map(float, v)), list(map(float, a))
    n = len(zl)
    for _ in range(n_steps):
        step = int(ist[I_STEP])
        t, t1 = t0 + step * dt, t0 + (step + 1) * dt
        zo = zl
        zn, vn, an = step_python(zl, vl, al, t, prm)
        if _touching_python(zl, t, prm) != _touching_python(zn, t1, prm):
            h = dt / SUBSTEPS
            sub = np.array(prm, dtype=float)
            sub[P_DT] = h
            for j in range(SUBSTEPS):
                zl, vl, al = step_python(zl, vl, al, t + j * h, sub)
        else:
            zl, vl, al = zn, vn, an
        ist[I_STEP] = step + 1
        while prm[P_FDT] > 0 and ist[I_FRAMES] < frames.shape[0]:
            tf = prm[P_FT0] + ist[I_FRAMES] * prm[P_FDT]
            if tf >= t1:
                break
            if tf >= t:
                frac = (tf - t) / dt
                row = [tf, prm[P_A] * math.sin(prm[P_W] * tf)]
                row += [a0 + frac * (b0 - a0) for a0, b0 in zip(zo, zl)]
                frames[int(ist[I_FRAMES])] = row
            ist[I_FRAMES] += 1
        if t >= prm[P_TAVG]:
            acc[A_ZSUM] += sum(zl) / n * dt
            acc[A_TSUM] += dt
    z[:], v[:], a[:] = np.array(zl), np.array(vl), np.array(al)
