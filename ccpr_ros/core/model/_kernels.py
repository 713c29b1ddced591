# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Compiled (numba ``@njit``) kernels of the plant models and the closed loop.

``cache=True`` keeps the compiled code on disk between runs; ``error_model='numpy'`` drops the
zero-division checks (each one a branch; a division by zero gives inf/nan as in numpy, and
every denominator here is guarded or physically non-zero).

Nothing here is public API: :mod:`ccpr_ros.core.model.plants` and :mod:`ccpr_ros.core.studies.simulation` wrap
it. The readable physics lives in :func:`ccpr_ros.core.model.plants.elastic_derivative_numpy` and
:func:`ccpr_ros.core.model.plants.paper_derivative_numpy`; the tests check these kernels against them.

Every rig constant reaches a kernel through one flat float64 vector ``par`` (layout ``I_*``
below, packed by :func:`ccpr_ros.core.model.plants.pack_params`), so a parameter sweep is a 2-D array
with one row per variant.

State vectors:

* ``paper``: ``y = [phi(4), phi_dot(4)]`` (8). The carrier position is not a state; it is
  recovered by Gauss-Newton forward kinematics, warm-started from ``guess`` (3), which every
  derivative evaluation updates in place.
* ``elastic``: ``y = [theta(4), theta_dot(4), p(3), p_dot(3)]`` (14).

The external force is given on the half-step grid ``t0 + j h / 2``: RK4 step ``n`` reads rows
``2n`` (stage 1), ``2n + 1`` (stages 2, 3) and ``2n + 2`` (stage 4), so the stages see exact
values of any disturbance signal.
"""

from __future__ import annotations

import math

import numba
from numba import njit, prange
import numpy as np

# Layout of the parameter vector ``par``.
I_ANCHORS = 0  # 12: anchors row-major (4, 3) [m]
I_R = 12  # winch radius [m]
I_MASS = 13  # carrier mass [kg]
I_GRAV = 14  # gravity [m/s^2]
I_GV = 15  # 4: G_v [V s^2/rad]
I_LV = 19  # 4: L_v [V s/rad]
I_SV = 23  # 4: S_v [V/(N m)]
I_EA = 27  # rope EA [N]
I_CA = 28  # rope damping per strain rate [N s]
I_UMAX = 29  # voltage limit [V]
I_RA = 30  # armature resistance [ohm]
I_IMAX = 31  # current limit [A], 0 = none
I_KEN = 32  # k_e N [V s/rad] (back-EMF at the winch-angle level)
I_KP = 33  # 4: PD K_lp [V/rad]
I_KD = 37  # 4: PD K_lv [V s/rad]
I_H = 41  # RK4 step [s]
N_PAR = 42

PAPER = 0
ELASTIC = 1
N_STATE = (8, 14)

_MIN_LENGTH = 1e-9  # [m] guards divisions by a rope length at an anchor or a zero free length
FK_TOL = 1e-12  # [m] Gauss-Newton step at which FK counts as converged (as kinematics.py)
FK_MAX_ITER = 50


# --------------------------------------------------------------------------- small linear algebra

@njit(cache=True, error_model='numpy')
def solve_inplace(a, b, n):
    """Solve ``a x = b`` for the leading ``n x n`` block by Gaussian elimination with partial
    pivoting; ``b`` is overwritten with ``x``, ``a`` is destroyed. Returns False if singular."""
    for k in range(n):
        piv = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                piv = i
        if big == 0.0:
            return False
        if piv != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[piv, j]
                a[piv, j] = tmp
            tmp = b[k]
            b[k] = b[piv]
            b[piv] = tmp
        for i in range(k + 1, n):
            f = a[i, k] / a[k, k]
            if f != 0.0:
                for j in range(k, n):
                    a[i, j] -= f * a[k, j]
                b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, n):
            s -= a[k, j] * b[j]
        b[k] = s / a[k, k]
    return True


@njit(cache=True, error_model='numpy', inline='always')
def _inv3_sym(m00, m01, m02, m11, m12, m22):
    """Inverse of a symmetric 3x3 matrix by cofactors, as its six distinct entries."""
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    inv = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
    return (c00 * inv, c01 * inv, c02 * inv, (m00 * m22 - m02 * m02) * inv,
            (m01 * m02 - m00 * m12) * inv, (m00 * m11 - m01 * m01) * inv)


# --------------------------------------------------------------------------- actuator

@njit(cache=True, error_model='numpy')
def saturate(u_in, theta_dot, par, u_out, sat):
    """Clip voltages to the drive's window; ``sat[i]`` is True exactly where clipping happened.

    The window is ``[-U_max, U_max]``, intersected with the current-limit window
    ``k_e N theta_dot +- R_a I_max`` when ``I_max > 0`` (armature current
    ``i = (u - k_e N theta_dot) / R_a``). If back-EMF puts the two windows apart (overspeed),
    the supply limit wins: the result is clipped to ``+-U_max`` last.
    """
    umax = par[I_UMAX]
    imax = par[I_IMAX]
    for i in range(4):
        lo = -umax
        hi = umax
        if imax > 0.0:
            emf = par[I_KEN] * theta_dot[i]
            lo = max(lo, emf - par[I_RA] * imax)
            hi = min(hi, emf + par[I_RA] * imax)
        v = u_in[i]
        if v > hi:
            v = hi
        if v < lo:
            v = lo
        if v > umax:
            v = umax
        if v < -umax:
            v = -umax
        u_out[i] = v
        sat[i] = v != u_in[i]


# --------------------------------------------------------------------------- elastic plant

@njit(cache=True, error_model='numpy')
def elastic_rates(y, u, f, par, locked, dy, tension, slack):
    """Derivative of the elastic model; also fills ``tension`` (4) [N] and ``slack`` (4).

    Rope i has free length ``L_i = R theta_i`` and stretched length ``l_i = |p - A_i|``;
    tension ``T_i = max(0, (EA (l_i - L_i) + c_A (l_dot_i - R theta_dot_i)) / L_i)`` while taut
    and exactly 0 when ``l_i <= L_i``. Winch: ``G theta_dd = u - L theta_d + S R T``; carrier:
    ``m p_dd = -sum T_i u_i - m g e_z + f``.
    """
    r = par[I_R]
    mass = par[I_MASS]
    ea = par[I_EA]
    ca = par[I_CA]
    vx = y[11]
    vy = y[12]
    vz = y[13]
    fx = f[0]
    fy = f[1]
    fz = f[2]
    for i in range(4):
        dx = y[8] - par[I_ANCHORS + 3 * i]
        dyy = y[9] - par[I_ANCHORS + 3 * i + 1]
        dz = y[10] - par[I_ANCHORS + 3 * i + 2]
        length = math.sqrt(dx * dx + dyy * dyy + dz * dz)
        lsafe = max(length, _MIN_LENGTH)
        ux = dx / lsafe
        uy = dyy / lsafe
        uz = dz / lsafe
        free = max(r * y[i], _MIN_LENGTH)
        t = 0.0
        if length <= free:
            slack[i] = True
        else:
            slack[i] = False
            ldot = ux * vx + uy * vy + uz * vz
            t = (ea * (length - free) + ca * (ldot - r * y[4 + i])) / free
            if t < 0.0:
                t = 0.0  # a rope cannot push, even while it contracts faster than damping allows
        tension[i] = t
        fx -= t * ux
        fy -= t * uy
        fz -= t * uz
        if locked:
            dy[i] = 0.0
            dy[4 + i] = 0.0
        else:
            dy[i] = y[4 + i]
            dy[4 + i] = (u[i] - par[I_LV + i] * y[4 + i] + par[I_SV + i] * r * t) / par[I_GV + i]
    dy[8] = vx
    dy[9] = vy
    dy[10] = vz
    dy[11] = fx / mass
    dy[12] = fy / mass
    dy[13] = fz / mass - par[I_GRAV]


# --------------------------------------------------------------------------- paper plant

@njit(cache=True, error_model='numpy')
def fk_gauss_newton(target, t0, par, p, ws):
    """Least-squares carrier position for four rope lengths ``target[t0:t0 + 4]``; ``p`` is the
    warm start and receives the solution. Returns the RMS length mismatch [m].

    Same iteration and tolerance as :func:`ccpr_ros.core.model.kinematics.forward_kinematics`. The
    last iteration's rope directions, lengths and ``(C^T C)^-1`` are left in ``ws`` (offsets
    ``_W_C``, ``_W_LEN``, ``_W_INV``) for the caller: they belong to the point before the final
    step, which is shorter than the tolerance (1e-12 m; in practice about 1e-15 m).

    When ``ws[_W_VALID]`` is 1 (set here; callers zero ``ws`` when ``p`` was moved by anyone
    else) those cached values predict the first Gauss-Newton step without a square root: the
    warm start of the next RK4 stage then needs two full iterations instead of three. The
    predictor only improves the start point; convergence is still decided by full iterations.
    """
    if ws[_W_VALID] == 1.0:
        g0 = g1 = g2 = 0.0
        for i in range(4):
            res = ws[_W_LEN + i] - target[t0 + i]
            g0 += ws[_W_C + 3 * i] * res
            g1 += ws[_W_C + 3 * i + 1] * res
            g2 += ws[_W_C + 3 * i + 2] * res
        p[0] -= ws[_W_INV] * g0 + ws[_W_INV + 1] * g1 + ws[_W_INV + 2] * g2
        p[1] -= ws[_W_INV + 1] * g0 + ws[_W_INV + 3] * g1 + ws[_W_INV + 4] * g2
        p[2] -= ws[_W_INV + 2] * g0 + ws[_W_INV + 4] * g1 + ws[_W_INV + 5] * g2
    ws[_W_VALID] = 1.0
    px = p[0]
    py = p[1]
    pz = p[2]
    acc = 0.0
    for _ in range(FK_MAX_ITER):
        m00 = m01 = m02 = m11 = m12 = m22 = 0.0
        g0 = g1 = g2 = 0.0
        acc = 0.0
        for i in range(4):
            dx = px - par[I_ANCHORS + 3 * i]
            dyy = py - par[I_ANCHORS + 3 * i + 1]
            dz = pz - par[I_ANCHORS + 3 * i + 2]
            length = max(math.sqrt(dx * dx + dyy * dyy + dz * dz), _MIN_LENGTH)
            inv_l = 1.0 / length
            ux = dx * inv_l
            uy = dyy * inv_l
            uz = dz * inv_l
            ws[_W_LEN + i] = length
            ws[_W_C + 3 * i] = ux
            ws[_W_C + 3 * i + 1] = uy
            ws[_W_C + 3 * i + 2] = uz
            res = length - target[t0 + i]
            acc += res * res
            m00 += ux * ux
            m01 += ux * uy
            m02 += ux * uz
            m11 += uy * uy
            m12 += uy * uz
            m22 += uz * uz
            g0 += ux * res
            g1 += uy * res
            g2 += uz * res
        i00, i01, i02, i11, i12, i22 = _inv3_sym(m00, m01, m02, m11, m12, m22)
        s0 = i00 * g0 + i01 * g1 + i02 * g2
        s1 = i01 * g0 + i11 * g1 + i12 * g2
        s2 = i02 * g0 + i12 * g1 + i22 * g2
        px -= s0
        py -= s1
        pz -= s2
        ws[_W_INV] = i00
        ws[_W_INV + 1] = i01
        ws[_W_INV + 2] = i02
        ws[_W_INV + 3] = i11
        ws[_W_INV + 4] = i12
        ws[_W_INV + 5] = i22
        if max(abs(s0), abs(s1), abs(s2)) < FK_TOL:
            break
    p[0] = px
    p[1] = py
    p[2] = pz
    # At the least-squares point the residual is orthogonal to the step, so the residual before
    # a sub-tolerance step equals the one after it to second order.
    return math.sqrt(acc / 4.0)


# Offsets into the paper model's scratch vector ``ws`` (no allocation per evaluation).
_W_C = 0  # 12: C rows u_i (index 3 i + a), left by the FK
_W_LEN = 12  # 4: rope lengths, left by the FK
_W_A = 16  # 4: s_i / G_i = m S_i R^2 / G_i (Woodbury weights)
_W_B = 20  # 4: beta = b / G
_W_Q = 24  # 4: J_dot p_dot
_W_T = 28  # 4: FK target lengths
_W_INV = 32  # 6: (C^T C)^-1 entries 00, 01, 02, 11, 12, 22, left by the FK
_W_VALID = 38  # 1 when C, l, (C^T C)^-1 above belong to the current FK warm start
N_WORK = 39


@njit(cache=True, error_model='numpy')
def paper_rates(y, u, f, par, locked, guess, dy, force, info, ws):
    """Derivative of the paper's model (eq. 19, motor angles as the states: doc/model.md).

    ``f`` (3) is the external force ON the carrier. ``guess`` (3) is the FK warm start, updated
    to the carrier position. ``force`` (4) receives the paper's rope forces ``F_nabla = C F``
    with ``F = m (p_dd + a_cc) - f`` (eqs. 5, 6, 18: the force the ropes must supply; the paper's
    ``P_p`` is ``-f``). ``info`` (4) receives ``p_dot`` (3) and the FK
    residual. ``ws`` is scratch of length ``N_WORK``, zeroed before the first call and whenever
    ``guess`` is changed from outside (it caches the FK linearisation, see
    :func:`fk_gauss_newton`).
    """
    r = par[I_R]
    mass = par[I_MASS]
    for i in range(4):
        ws[_W_T + i] = r * y[i]
    fkres = fk_gauss_newton(ws, _W_T, par, guess, ws)  # also leaves C, l, (C^T C)^-1 in ws
    i00 = ws[_W_INV]
    i01 = ws[_W_INV + 1]
    i02 = ws[_W_INV + 2]
    i11 = ws[_W_INV + 3]
    i12 = ws[_W_INV + 4]
    i22 = ws[_W_INV + 5]
    # J+ = (J^T J)^-1 J^T = R M C^T with M = (C^T C)^-1, never formed: p_dot = R M C^T phi_dot
    t0 = t1 = t2 = 0.0
    for i in range(4):
        t0 += ws[_W_C + 3 * i] * y[4 + i]
        t1 += ws[_W_C + 3 * i + 1] * y[4 + i]
        t2 += ws[_W_C + 3 * i + 2] * y[4 + i]
    v0 = r * (i00 * t0 + i01 * t1 + i02 * t2)
    v1 = r * (i01 * t0 + i11 * t1 + i12 * t2)
    v2 = r * (i02 * t0 + i12 * t1 + i22 * t2)
    # q = J_dot p_dot with J_dot_i = (v - u_i (u_i . v)) / (R l_i); w = J+ q
    vv = v0 * v0 + v1 * v1 + v2 * v2
    t0 = t1 = t2 = 0.0
    for i in range(4):
        cx = ws[_W_C + 3 * i]
        cy = ws[_W_C + 3 * i + 1]
        cz = ws[_W_C + 3 * i + 2]
        uv = cx * v0 + cy * v1 + cz * v2
        qi = (vv - uv * uv) / (r * ws[_W_LEN + i])
        ws[_W_Q + i] = qi
        t0 += cx * qi
        t1 += cy * qi
        t2 += cz * qi
    w0 = r * (i00 * t0 + i01 * t1 + i02 * t2)
    w1 = r * (i01 * t0 + i11 * t1 + i12 * t2)
    w2 = r * (i02 * t0 + i12 * t1 + i22 * t2)
    # The part of F that does not depend on phi_dd: m (a_cc - J+ q) - f
    fb0 = -mass * w0 - f[0]
    fb1 = -mass * w1 - f[1]
    fb2 = mass * (par[I_GRAV] - w2) - f[2]
    # (G + m S R C J+) phi_dd = b with b = u - L phi_dot - S R C fb. C J+ = R C M C^T, so the
    # matrix is D + diag(s) C M C^T (D = diag(G), s_i = m S_i R^2) and Woodbury gives
    # phi_dd = beta - (s / G) C N^-1 C^T beta, beta = b / G, N = C^T diag(1 + s / G) C
    # (3 x 3): the same solution as the 4 x 4 system, without eliminating it.
    n00 = n01 = n02 = n11 = n12 = n22 = 0.0
    t0 = t1 = t2 = 0.0
    for i in range(4):
        sr = par[I_SV + i] * r
        cx = ws[_W_C + 3 * i]
        cy = ws[_W_C + 3 * i + 1]
        cz = ws[_W_C + 3 * i + 2]
        g = par[I_GV + i]
        beta = (u[i] - par[I_LV + i] * y[4 + i] - sr * (cx * fb0 + cy * fb1 + cz * fb2)) / g
        ws[_W_B + i] = beta
        ratio = mass * sr * r / g
        ws[_W_A + i] = ratio
        wgt = 1.0 + ratio
        n00 += wgt * cx * cx
        n01 += wgt * cx * cy
        n02 += wgt * cx * cz
        n11 += wgt * cy * cy
        n12 += wgt * cy * cz
        n22 += wgt * cz * cz
        t0 += cx * beta
        t1 += cy * beta
        t2 += cz * beta
    k00, k01, k02, k11, k12, k22 = _inv3_sym(n00, n01, n02, n11, n12, n22)
    d0 = k00 * t0 + k01 * t1 + k02 * t2
    d1 = k01 * t0 + k11 * t1 + k12 * t2
    d2 = k02 * t0 + k12 * t1 + k22 * t2
    # p_dd = J+ (phi_dd - q); F = m (p_dd + a_cc) - f; F_nabla = C F
    t0 = t1 = t2 = 0.0
    for i in range(4):
        cx = ws[_W_C + 3 * i]
        cy = ws[_W_C + 3 * i + 1]
        cz = ws[_W_C + 3 * i + 2]
        acc = ws[_W_B + i] - ws[_W_A + i] * (cx * d0 + cy * d1 + cz * d2)
        if locked:
            acc = 0.0
        dy[4 + i] = acc
        dy[i] = 0.0 if locked else y[4 + i]
        e = acc - ws[_W_Q + i]
        t0 += cx * e
        t1 += cy * e
        t2 += cz * e
    big0 = mass * r * (i00 * t0 + i01 * t1 + i02 * t2) - f[0]
    big1 = mass * r * (i01 * t0 + i11 * t1 + i12 * t2) - f[1]
    big2 = mass * (r * (i02 * t0 + i12 * t1 + i22 * t2) + par[I_GRAV]) - f[2]
    for i in range(4):
        force[i] = ws[_W_C + 3 * i] * big0 + ws[_W_C + 3 * i + 1] * big1 \
            + ws[_W_C + 3 * i + 2] * big2
    info[0] = v0
    info[1] = v1
    info[2] = v2
    info[3] = fkres


# --------------------------------------------------------------------------- RK4

@njit(cache=True, error_model='numpy')
def rates(model, y, u, f, par, locked, guess, dy, force, slack, info, ws):
    """One derivative evaluation of either model (used outside the hot loop). Fills ``force``
    (rope force), ``slack`` and, for the paper model, ``info`` = (p_dot, fk residual); ``ws``
    is the paper model's scratch (see :func:`paper_rates`)."""
    if model == PAPER:
        paper_rates(y, u, f, par, locked, guess, dy, force, info, ws)
        for i in range(4):
            slack[i] = force[i] > 0.0  # the projection would need the rope to push
    else:
        elastic_rates(y, u, f, par, locked, dy, force, slack)


# RK4 stage table: stage s evaluates at y + _RK_C[s] h k_{s-1}, force row 2 n + _RK_ROW[s].
# One call site per model keeps the compiled code (and the compile time) small.
_RK_C = (0.0, 0.5, 0.5, 1.0)
_RK_ROW = (0, 1, 1, 2)
_RK_W = (1.0, 2.0, 2.0, 1.0)


@njit(cache=True, error_model='numpy')
def _rk4_elastic(y, u, fgrid, j0, nsteps, par, locked, work, force, slack):
    h = par[I_H]
    n = y.shape[0]
    k = work[0]
    acc = work[1]
    yt = work[2]
    for s in range(nsteps):
        row = 2 * (j0 + s)
        for i in range(n):
            yt[i] = y[i]
            acc[i] = 0.0
        for stage in range(4):
            if stage > 0:
                c = _RK_C[stage] * h
                for i in range(n):
                    yt[i] = y[i] + c * k[i]
            elastic_rates(yt, u, fgrid[row + _RK_ROW[stage]], par, locked, k, force, slack)
            w = _RK_W[stage]
            for i in range(n):
                acc[i] += w * k[i]
        for i in range(n):
            y[i] += h / 6.0 * acc[i]


@njit(cache=True, error_model='numpy')
def _rk4_paper(y, u, fgrid, j0, nsteps, par, locked, guess, work, force, info, ws):
    h = par[I_H]
    n = y.shape[0]
    k = work[0]
    acc = work[1]
    yt = work[2]
    for s in range(nsteps):
        row = 2 * (j0 + s)
        for i in range(n):
            yt[i] = y[i]
            acc[i] = 0.0
        for stage in range(4):
            if stage > 0:
                c = _RK_C[stage] * h
                for i in range(n):
                    yt[i] = y[i] + c * k[i]
            paper_rates(yt, u, fgrid[row + _RK_ROW[stage]], par, locked, guess, k, force, info,
                        ws)
            w = _RK_W[stage]
            for i in range(n):
                acc[i] += w * k[i]
        for i in range(n):
            y[i] += h / 6.0 * acc[i]


@njit(cache=True, error_model='numpy')
def integrate(model, y, u, fgrid, j0, nsteps, par, locked, guess, work, force, slack, info, ws):
    """``nsteps`` classical RK4 steps of size ``par[I_H]`` with ``u`` held, in place on ``y``.

    ``fgrid`` rows ``2 (j0 + n) .. 2 (j0 + n) + 2`` are the external force at the start, middle
    and end of step n. ``work`` is scratch of shape (5, len(y)); ``guess`` and ``ws`` are the
    paper model's FK warm start and scratch (:func:`paper_rates`). ``force``/``slack``/``info``
    hold the last stage's outputs (not the end state's).
    """
    if model == PAPER:
        _rk4_paper(y, u, fgrid, j0, nsteps, par, locked, guess, work, force, info, ws)
    else:
        _rk4_elastic(y, u, fgrid, j0, nsteps, par, locked, work, force, slack)


# --------------------------------------------------------------------------- closed-loop rest

@njit(cache=True, error_model='numpy')
def _elastic_rest_residual(x, par, theta_ref, bias, res, unilateral):
    """Residual of the held closed-loop rest of the elastic model, ``x = [p(3), theta(4)]``.

    Rows 0-2: force on the carrier ``-sum T_i u_i - m g e_z`` [N]; rows 3-6: winch balance
    ``kp (theta_ref - theta) + bias + S R T`` [V]. Newton uses the linear tension (smooth, so it
    converges); ``unilateral`` clips it at 0 as the plant does, for the final check.
    """
    r = par[I_R]
    ea = par[I_EA]
    res[0] = 0.0
    res[1] = 0.0
    res[2] = -par[I_MASS] * par[I_GRAV]
    for i in range(4):
        dx = x[0] - par[I_ANCHORS + 3 * i]
        dyy = x[1] - par[I_ANCHORS + 3 * i + 1]
        dz = x[2] - par[I_ANCHORS + 3 * i + 2]
        length = math.sqrt(dx * dx + dyy * dyy + dz * dz)
        free = r * x[3 + i]
        t = ea * (length - free) / free
        if unilateral and t < 0.0:
            t = 0.0
        res[0] -= t * dx / length
        res[1] -= t * dyy / length
        res[2] -= t * dz / length
        res[3 + i] = par[I_KP + i] * (theta_ref[i] - x[3 + i]) + bias[i] \
            + par[I_SV + i] * r * t


@njit(cache=True, error_model='numpy')
def elastic_rest(par, theta_ref, bias, p0, y):
    """Rest state of the elastic closed loop; writes ``y`` (14). Returns the residual [N or V]
    with the plant's unilateral ropes: about 1e-11 at a true rest, large when the rest would
    need a rope to push (then there is no rest, and the run starts off balance).

    Unknowns: carrier position p and winch angles theta, such that the carrier is in force
    balance with the rope tensions AND each winch's PD voltage ``kp (theta_ref - theta) + bias``
    is the holding voltage ``-S R T`` (winch at rest). Newton with a central-difference
    Jacobian, from ``p0`` and ``theta_ref``.
    """
    x = np.empty(7)
    for a in range(3):
        x[a] = p0[a]
    for i in range(4):
        x[3 + i] = theta_ref[i]
    res = np.empty(7)
    rp = np.empty(7)
    rm = np.empty(7)
    jac = np.empty((7, 7))
    xp = np.empty(7)
    norm = 0.0
    for _ in range(60):
        _elastic_rest_residual(x, par, theta_ref, bias, res, False)
        for j in range(7):
            hstep = 1e-7 * max(1.0, abs(x[j]))
            for k in range(7):
                xp[k] = x[k]
            xp[j] = x[j] + hstep
            _elastic_rest_residual(xp, par, theta_ref, bias, rp, False)
            xp[j] = x[j] - hstep
            _elastic_rest_residual(xp, par, theta_ref, bias, rm, False)
            for k in range(7):
                jac[k, j] = (rp[k] - rm[k]) / (2.0 * hstep)
        for k in range(7):
            res[k] = -res[k]
        if not solve_inplace(jac, res, 7):
            break
        norm = 0.0
        for k in range(7):
            x[k] += res[k]
            norm = max(norm, abs(res[k]))
        if norm < 1e-14 * max(1.0, abs(x[3])):
            break
    _elastic_rest_residual(x, par, theta_ref, bias, res, True)
    for i in range(4):
        y[i] = x[3 + i]
        y[4 + i] = 0.0
    for a in range(3):
        y[8 + a] = x[a]
        y[11 + a] = 0.0
    worst = 0.0
    for k in range(7):
        worst = max(worst, abs(res[k]))
    return worst


@njit(cache=True, error_model='numpy')
def paper_rest(par, theta_ref, bias, p0, y, guess):
    """Rest state of the paper's closed loop; writes ``y`` (8) and ``guess`` (3).

    Fixed point of ``phi = theta_ref + (bias - S R C(FK(phi)) m a_cc) / kp``: the PD voltage
    equals the paper's holding voltage ``S R F`` with ``F = C m a_cc``. A winch with ``kp = 0``
    keeps ``phi = theta_ref``. Returns the last change of phi [rad].
    """
    r = par[I_R]
    mg = par[I_MASS] * par[I_GRAV]
    for a in range(3):
        guess[a] = p0[a]
    phi = np.empty(4)
    for i in range(4):
        phi[i] = theta_ref[i]
    target = np.empty(4)
    ws = np.zeros(N_WORK)
    change = 0.0
    for _ in range(200):
        for i in range(4):
            target[i] = r * phi[i]
        fk_gauss_newton(target, 0, par, guess, ws)
        change = 0.0
        for i in range(4):
            kp = par[I_KP + i]
            if kp <= 0.0:
                continue
            dx = guess[0] - par[I_ANCHORS + 3 * i]
            dyy = guess[1] - par[I_ANCHORS + 3 * i + 1]
            dz = guess[2] - par[I_ANCHORS + 3 * i + 2]
            length = math.sqrt(dx * dx + dyy * dyy + dz * dz)
            hold = par[I_SV + i] * r * mg * dz / length
            new = theta_ref[i] + (bias[i] - hold) / kp
            change = max(change, abs(new - phi[i]))
            phi[i] = new
        if change < 1e-15 * max(1.0, abs(phi[0])):
            break
    for i in range(4):
        target[i] = r * phi[i]
        y[i] = phi[i]
        y[4 + i] = 0.0
    fk_gauss_newton(target, 0, par, guess, ws)
    return change


# --------------------------------------------------------------------------- closed loop

@njit(cache=True, error_model='numpy')
def closed_loop(model, par, nsub, theta_ref, dtheta_ref, uff, fgrid, p0, every,
                out_t, out_p, out_theta, out_dtheta, out_u, out_ucmd, out_sat, out_force,
                out_slack, out_fkres):
    """The closed loop of eq. 20 at the control rate: PD (+ ``uff``) -> saturation -> ZOH ->
    ``nsub`` RK4 steps per tick. Starts at the closed loop's own rest state (see
    :func:`elastic_rest` / :func:`paper_rest`). Records every ``every``-th tick into the
    ``out_*`` arrays (row = recorded tick). Returns the rest-state solver residual.
    """
    nticks = theta_ref.shape[0]
    n = N_STATE[model]
    y = np.empty(n)
    guess = np.empty(3)
    probe = np.empty(3)
    bias = np.empty(4)
    for i in range(4):
        bias[i] = par[I_KD + i] * dtheta_ref[0, i] + uff[0, i]
    if model == PAPER:
        rest = paper_rest(par, theta_ref[0], bias, p0, y, guess)
    else:
        rest = elastic_rest(par, theta_ref[0], bias, p0, y)
        for a in range(3):
            guess[a] = y[8 + a]
    work = np.empty((5, n))
    ws = np.zeros(N_WORK)
    ws_probe = np.zeros(N_WORK)
    dy = np.empty(n)
    force = np.empty(4)
    slack = np.zeros(4, dtype=numba.boolean)
    info = np.zeros(4)
    ucmd = np.empty(4)
    u = np.empty(4)
    sat = np.zeros(4, dtype=numba.boolean)
    period = par[I_H] * nsub
    rec = 0
    for k in range(nticks):
        for i in range(4):
            ucmd[i] = par[I_KP + i] * (theta_ref[k, i] - y[i]) \
                + par[I_KD + i] * (dtheta_ref[k, i] - y[4 + i]) + uff[k, i]
        saturate(ucmd, y[4:8], par, u, sat)
        if k % every == 0 and rec < out_t.shape[0]:
            # Outputs at the tick: the state, and the rope force with this tick's voltage.
            # Copies of the FK warm start and cache, so recording does not change the path.
            for a in range(3):
                probe[a] = guess[a]
            for a in range(N_WORK):
                ws_probe[a] = ws[a]
            rates(model, y, u, fgrid[2 * k * nsub], par, False, probe, dy, force, slack, info,
                  ws_probe)
            out_t[rec] = k * period
            if model == PAPER:
                for a in range(3):
                    out_p[rec, a] = probe[a]
                out_fkres[rec] = info[3]
            else:
                for a in range(3):
                    out_p[rec, a] = y[8 + a]
                out_fkres[rec] = 0.0
            for i in range(4):
                out_theta[rec, i] = y[i]
                out_dtheta[rec, i] = y[4 + i]
                out_u[rec, i] = u[i]
                out_ucmd[rec, i] = ucmd[i]
                out_sat[rec, i] = sat[i]
                out_force[rec, i] = force[i]
                out_slack[rec, i] = slack[i]
            rec += 1
        integrate(model, y, u, fgrid, k * nsub, nsub, par, False, guess, work, force, slack,
                  info, ws)
    return rest


@njit(cache=True, error_model='numpy', parallel=True)
def closed_loop_batch(model, pars, nsub, theta_ref, dtheta_ref, uff, ref_index, fgrid, f_index,
                      p0, every, out_t, out_p, out_theta, out_dtheta, out_u, out_ucmd, out_sat,
                      out_force, out_slack, out_fkres, rest):
    """:func:`closed_loop` for every row of ``pars`` (variants) in parallel (``prange``).

    References are shared through indices, so a sweep over, say, the mass does not copy them:
    variant v uses ``theta_ref[ref_index[v]]`` (also ``dtheta_ref``, ``uff``, ``p0``) and
    ``fgrid[f_index[v]]``. Outputs have a leading variant axis.
    """
    for v in prange(pars.shape[0]):
        ri = ref_index[v]
        fi = f_index[v]
        rest[v] = closed_loop(model, pars[v], nsub, theta_ref[ri], dtheta_ref[ri], uff[ri],
                              fgrid[fi], p0[ri], every, out_t[v], out_p[v], out_theta[v],
                              out_dtheta[v], out_u[v], out_ucmd[v], out_sat[v], out_force[v],
                              out_slack[v], out_fkres[v])
