"""The per-step maths of :mod:`models`, compiled with numba (the hot path of the closed loop).

Each kernel is a line-for-line transcription of the Python reference it replaces
(:func:`models.model.reference_kinematics`, :meth:`models.thrusters.ThrusterModel.realize`,
the plant's step and measurement, the controller's law): the same formulas in the same
order of operations, so results agree with the references to round-off (tests compare
them). What numba buys is the absence of Python's per-operation cost: a closed-loop step
is a few hundred scalar operations, which numpy and plain floats spend ~100 us on.

Data layout (pinocchio style, constants apart from per-step buffers):

* model constants: one float64 array per :class:`~models.model.UvmsModel` (``C_*``
  offsets), its ``kernel_constants``, built once with the model;
* per-step buffers: one flat float64 array per :class:`~models.model.UvmsData` (``D_*``
  offsets: ``q_all``, ``Gamma``, ``Lambda``, ``K``, ``M_u``, ``D_u``), whose views are the
  data's public attributes; the plant's state in another (``S_*`` offsets), its
  parameters in a third (``P_*``, thrusters ``T_*``);
* the closed loop (:func:`loop_step`, what :func:`models.simulate` calls once a control
  step, after the allocation): a run's record (``R_*``, one row a step, the series of
  the result), a work array (``W_*``: the next problem's ``A`` and ``b``, settings) and
  the loop's constants (``L_*``: both models' and the plant's parameters).

Scratch space lives in the buffers (``S_SCRATCH``, ``W_APPLIED``) and
kernels index by offset rather than slice: a step allocates nothing and counts no
references (each view costs an atomic reference count both ways).

Kernels never raise: a configuration the kinematics refuses returns a negative code
(``WORKSPACE``, ``SINGULAR``, ``NON_FINITE``, ``BAD_SHAPE``; the plant's step also
``STEP_BAD_SHAPE``, ``STEP_SOLVE_FALLBACK``; the loop's step ``LOOP_*``) and the Python
caller raises the error the reference raises, with its message (the reference is run to
write it).

Signatures are explicit (:data:`SIGNATURES`): :func:`load` compiles every kernel (or
loads it from numba's disk cache, ``cache=True``) when the first model is made, never in
the middle of a run, and afterwards a call with an unexpected argument type raises
``TypeError`` instead of compiling anew.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

# -- layout of the model constants (one array per UvmsModel) ------------------------------
C_LENGTHS = 0         # (2, 3) link lengths, m
C_BASE = 6            # (2, 2) arm bases, body frame, m
C_ELBOW = 10          # (2,) sign of sin q2
C_VALVE_CENTRE = 12   # (2,) m
C_GRASP_RADIUS = 14
C_TOOL_OFFSET = 15    # rad
C_CLAMP_POINT = 16    # (2,) m
C_CLAMP_ANGLE = 18    # rad
C_SINGULAR = 19       # smallest |sin q2|
C_COM = 20            # (2, 3) centre-of-mass distances, m
C_MASS_SQRT = 26      # (22,)
C_DRAG_SQRT = 48      # (22,)
C_VALVE_COULOMB = 70  # N m
C_VALVE_VISCOUS = 71  # N m s / rad
C_VALVE_STRIBECK = 72  # rad / s
C_SIZE = 73

# -- layout of a UvmsData buffer ----------------------------------------------------------
D_Q_ALL = 0     # (10,)
D_GAMMA = 10    # (12, 4) row-major
D_LAMBDA = 58   # (10, 4)
D_K = 98        # (22, 4)
D_M = 186       # (4, 4)
D_D = 202       # (4, 4)
D_SIZE = 218

# -- layout of the plant's state buffer ---------------------------------------------------
S_Q = 0           # (4,) q_u
S_QD = 4          # (4,) q_u'
S_HELD = 8        # (8,) thruster commands held (after limits and tilt rate)
S_JOINT = 16      # (6,) joint torques of the last step (backlash load)
S_APPLIED = 22    # (12,) what reached the plant at the last step
S_COMMANDS = 34   # (8,) thruster commands of the last step (before limits)
S_MEASURED = 42   # (4,) the controller's view of q_u
S_STIFF = 46      # (4, 4) M_u + h D_lin of the last step (kept for the fallback solve)
S_FORCE = 62      # (4,) its right-hand side
S_SCRATCH = 66    # (38,) the step's working arrays (no allocation a step): see _step
S_SIZE = 104

# -- layout of the plant's parameters (thrusters from T_OFFSET on) ------------------------
P_FRICTION_COULOMB = 0
P_FRICTION_LOAD = 1
P_FRICTION_STRIBECK = 2
P_BACKLASH_LEAD = 3     # half gap, rad
P_BACKLASH_SCALE = 4    # N m
P_CURRENT = 5           # (2,) world, m/s
P_DRAG = 7              # (2,) surge, sway, N s/m
P_VALVE_COULOMB = 9     # the plant's (rusty) tau_c, N m
P_STEP = 10             # s
P_GAIN = 11             # (4,)
T_OFFSET = 15
P_SIZE = T_OFFSET + 37

# -- layout of the thruster constants (ThrusterModel.kernel_constants) --------------------
T_HPINV = 0     # (4, 3) least-norm inverse of the horizontal map
T_VPINV = 12    # (4, 3) of the vertical map
T_SIN = 24      # (4,) sin of the arm angles
T_COS = 28      # (4,)
T_RADIUS = 32
T_MAX_THRUST = 33
T_MAX_TILT = 34
T_MAX_TILT_RATE = 35
T_BUOYANCY = 36
T_SIZE = 37

# -- return codes (negative: no result written) -------------------------------------------
NON_FINITE = -1.0
WORKSPACE = -2.0      # -2 - arm
SINGULAR = -4.0       # -4 - arm
BAD_SHAPE = -10.0
SOLVE_FALLBACK = 1    # _step: M_u + h D_lin not positive definite; solve in Python

_KW = {"cache": True, "error_model": "numpy", "nogil": True}
_F8 = types.float64
_RO = types.Array(_F8, 1, "A", readonly=True)   # inputs
_RW = types.Array(_F8, 1, "C")                  # buffers written


@njit(**_KW)
def _arm(k, d, arm, x, y, c, s, psi, px, py, phi, dpx, dpy, dphi):
    """One arm: IK, its rows of Gamma / Lambda / K (see models.model._arm_solution)."""
    cos, sin, atan2 = math.cos, math.sin, math.atan2
    l1 = k[C_LENGTHS + 3 * arm]
    l2 = k[C_LENGTHS + 3 * arm + 1]
    l3 = k[C_LENGTHS + 3 * arm + 2]
    bx = k[C_BASE + 2 * arm]
    by = k[C_BASE + 2 * arm + 1]
    dx, dy = px - x, py - y
    pbx, pby = c * dx + s * dy, -s * dx + c * dy
    phr = phi - psi
    c123, s123 = cos(phr), sin(phr)
    wx, wy = pbx - bx - l3 * c123, pby - by - l3 * s123
    c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c2 <= 1.0:  # also catches NaN
        return WORKSPACE - arm
    s2 = k[C_ELBOW + arm] * math.sqrt(1.0 - c2 * c2)
    if abs(s2) < k[C_SINGULAR]:
        return SINGULAR - arm
    q2 = atan2(s2, c2)
    q1 = atan2(wy, wx) - atan2(l2 * s2, l1 + l2 * c2)
    c1, s1 = cos(q1), sin(q1)
    c12, s12 = cos(q1 + q2), sin(q1 + q2)
    inv_det = 1.0 / (l1 * l2 * s2)
    a11, a12 = l2 * c12 * inv_det, l2 * s12 * inv_det
    a21, a22 = -(l1 * c1 + l2 * c12) * inv_det, -(l1 * s1 + l2 * s12) * inv_det
    e3x, e3y = l3 * s123, -l3 * c123
    tvx, tvy = c * dpx + s * dpy, -s * dpx + c * dpy
    wx0, wy0 = -c, s
    wx1, wy1 = -s, -c
    wx2, wy2 = pby - e3x, -pbx - e3y
    wx3, wy3 = tvx + e3x * dphi, tvy + e3y * dphi
    r10, r11 = a11 * wx0 + a12 * wy0, a11 * wx1 + a12 * wy1
    r12, r13 = a11 * wx2 + a12 * wy2, a11 * wx3 + a12 * wy3
    r20, r21 = a21 * wx0 + a22 * wy0, a21 * wx1 + a22 * wy1
    r22, r23 = a21 * wx2 + a22 * wy2, a21 * wx3 + a22 * wy3
    g = (r10, r11, r12, r13, r20, r21, r22, r23,
         -r10 - r20, -r11 - r21, -1.0 - r12 - r22, dphi - r13 - r23)
    q_all = D_Q_ALL + 3 + 3 * arm
    d[q_all] = q1
    d[q_all + 1] = q2
    d[q_all + 2] = phr - q1 - q2
    gamma = D_GAMMA + 4 * (6 + 3 * arm)
    lam = D_LAMBDA + 4 * (3 + 3 * arm)
    for i in range(12):
        d[gamma + i] = g[i]
        d[lam + i] = g[i]
    # Link centres of mass and joint origins (body frame, from the vehicle origin).
    a1 = k[C_COM + 3 * arm]
    a2 = k[C_COM + 3 * arm + 1]
    a3 = k[C_COM + 3 * arm + 2]
    o1x, o1y = bx + l1 * c1, by + l1 * s1
    o2x, o2y = o1x + l2 * c12, o1y + l2 * s12
    k1x, k1y = bx + a1 * c1, by + a1 * s1
    k2x, k2y = o1x + a2 * c12, o1y + a2 * s12
    k3x, k3y = o2x + a3 * c123, o2y + a3 * s123
    # Link twists K = Q T + P G (models.model): Q T the vehicle's rigid motion carried to
    # the link's centre of mass, P the lever arms of the joints up to this link.
    kx = (k1x, k2x, k3x)
    ky = (k1y, k2y, k3y)
    ox = (bx, o1x, o2x)  # joint j's origin
    oy = (by, o1y, o2y)
    for link in range(3):
        row = D_K + 4 * 3 * (3 * arm + link)
        for col in range(4):
            vx = 0.0
            vy = 0.0
            w = 0.0
            for j in range(link + 1):
                gj = g[4 * j + col]
                vx += (oy[j] - ky[link]) * gj
                vy += (kx[link] - ox[j]) * gj
                w += gj
            if col == 0:
                d[row + col] = c + vx
                d[row + 4 + col] = -s + vy
                d[row + 8 + col] = w
            elif col == 1:
                d[row + col] = s + vx
                d[row + 4 + col] = c + vy
                d[row + 8 + col] = w
            elif col == 2:
                d[row + col] = -ky[link] + vx
                d[row + 4 + col] = kx[link] + vy
                d[row + 8 + col] = 1.0 + w
            else:
                d[row + col] = vx
                d[row + 4 + col] = vy
                d[row + 8 + col] = w
    return max(abs(o2x + l3 * c123 - pbx), abs(o2y + l3 * s123 - pby))


@njit(**_KW)
def _kinematics(k, d, x, y, psi, qV):
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi)
            and math.isfinite(qV)):
        return NON_FINITE
    c, s = math.cos(psi), math.sin(psi)
    cv, sv = math.cos(qV), math.sin(qV)
    r = k[C_GRASP_RADIUS]
    rw = _arm(k, d, 0, x, y, c, s, psi, k[C_VALVE_CENTRE] + r * cv,
              k[C_VALVE_CENTRE + 1] + r * sv, qV + k[C_TOOL_OFFSET], -r * sv, r * cv, 1.0)
    if rw < 0.0:
        return rw
    rc = _arm(k, d, 1, x, y, c, s, psi, k[C_CLAMP_POINT], k[C_CLAMP_POINT + 1],
              k[C_CLAMP_ANGLE], 0.0, 0.0, 0.0)
    if rc < 0.0:
        return rc
    d[D_Q_ALL] = x
    d[D_Q_ALL + 1] = y
    d[D_Q_ALL + 2] = psi
    d[D_Q_ALL + 9] = qV
    # Vehicle rows: Gamma rows 0, 1 (body-frame surge and sway) and K rows 18, 19.
    for base in (D_GAMMA, D_K + 4 * 18):
        d[base] = c
        d[base + 1] = s
        d[base + 4] = -s
        d[base + 5] = c
    return max(rw, rc)


@njit(**_KW)
def _dynamics(k, d):
    """M_u = K^T diag(m) K and D_u = K^T diag(b) K over the 22 twist components.

    Row by row: each twist row's four scaled entries once, added to the ten entries of
    each upper triangle (every entry's sum over the rows in row order, as a sum entry
    by entry takes it: the same floating-point result, with half the products)."""
    for i in range(16):
        d[D_M + i] = 0.0
        d[D_D + i] = 0.0
    for row in range(22):
        base = D_K + 4 * row
        for out, scales in ((D_M, C_MASS_SQRT), (D_D, C_DRAG_SQRT)):
            scale = k[scales + row]
            e0, e1 = d[base] * scale, d[base + 1] * scale
            e2, e3 = d[base + 2] * scale, d[base + 3] * scale
            d[out] += e0 * e0
            d[out + 1] += e0 * e1
            d[out + 2] += e0 * e2
            d[out + 3] += e0 * e3
            d[out + 5] += e1 * e1
            d[out + 6] += e1 * e2
            d[out + 7] += e1 * e3
            d[out + 10] += e2 * e2
            d[out + 11] += e2 * e3
            d[out + 15] += e3 * e3
    for i in range(4):
        for j in range(i + 1, 4):
            d[D_M + 4 * j + i] = d[D_M + 4 * i + j]
            d[D_D + 4 * j + i] = d[D_D + 4 * i + j]


@njit(**_KW)
def kinematics(k, d, x, y, psi, qV):
    """``q_all``, ``Gamma``, ``Lambda`` and ``K`` at ``q_u = (x, y, psi, qV)`` into ``d``.

    Returns the closure residual (m, >= 0) or a negative code (nothing trustworthy
    written: the caller raises).
    """
    if k.shape[0] != C_SIZE or d.shape[0] != D_SIZE:
        return BAD_SHAPE
    return _kinematics(k, d, x, y, psi, qV)


@njit(**_KW)
def dynamics(k, d):
    """``M_u``, ``D_u`` from the ``K`` of the last :func:`kinematics` into ``d``."""
    if k.shape[0] == C_SIZE and d.shape[0] == D_SIZE:
        _dynamics(k, d)


@njit(**_KW)
def _demand(k, d, q, qd, q_d, qd_d, qdd_d, kp, kd, feedforward, u):
    """:func:`demand` without the shape checks (loop_step has the same law inline, on
    offsets)."""
    closure = _kinematics(k, d, q[0], q[1], q[2], q[3])
    if closure < 0.0:
        return closure
    _dynamics(k, d)
    acceleration = (qdd_d[0] + kd[0] * (qd_d[0] - qd[0]) + kp[0] * (q_d[0] - q[0]),
                    qdd_d[1] + kd[1] * (qd_d[1] - qd[1]) + kp[1] * (q_d[1] - q[1]),
                    qdd_d[2] + kd[2] * (qd_d[2] - qd[2]) + kp[2] * (q_d[2] - q[2]),
                    qdd_d[3] + kd[3] * (qd_d[3] - qd[3]) + kp[3] * (q_d[3] - q[3]))
    for i in range(4):
        ma = 0.0
        dq = 0.0
        for j in range(4):
            ma += d[D_M + 4 * i + j] * acceleration[j]
            dq += d[D_D + 4 * i + j] * qd[j]
        u[i] = ma + dq
    if feedforward:
        v = qd[3]
        u[3] += k[C_VALVE_COULOMB] * math.tanh(v / k[C_VALVE_STRIBECK]) + k[C_VALVE_VISCOUS] * v
    return closure


@njit(**_KW)
def demand(k, d, q, qd, q_d, qd_d, qdd_d, kp, kd, feedforward, u):
    """The controller's step on the nominal model: kinematics and dynamics at the
    measured ``q`` into ``d``, then ``u = M_u (q''_d + K_D e' + K_P e) + D_u q' (+ f_V)``.

    Returns the closure residual or a negative code (``BAD_SHAPE`` for inputs that are
    not of length 4).
    """
    if (k.shape[0] != C_SIZE or d.shape[0] != D_SIZE or q.shape[0] != 4 or qd.shape[0] != 4
            or q_d.shape[0] != 4 or qd_d.shape[0] != 4 or qdd_d.shape[0] != 4
            or kp.shape[0] != 4 or kd.shape[0] != 4 or u.shape[0] != 4):
        return BAD_SHAPE
    return _demand(k, d, q, qd, q_d, qd_d, qdd_d, kp, kd, feedforward, u)


@njit(**_KW)
def _measure(nominal, p, d, state):
    """The controller's view of q_u (models.plant.Plant.measure) into the state buffer."""
    x, y, psi, qV = d[D_Q_ALL], d[D_Q_ALL + 1], d[D_Q_ALL + 2], d[D_Q_ALL + 9]
    e0, e1, e2 = d[D_Q_ALL + 3], d[D_Q_ALL + 4], d[D_Q_ALL + 5]
    lead = p[P_BACKLASH_LEAD]
    if lead:
        scale = p[P_BACKLASH_SCALE]
        e0 = e0 + lead * math.tanh(state[S_JOINT] / scale)
        e1 = e1 + lead * math.tanh(state[S_JOINT + 1] / scale)
        e2 = e2 + lead * math.tanh(state[S_JOINT + 2] / scale)
    # Nominal forward kinematics of the working tool (models.model.tool_pose).
    l1, l2, l3 = nominal[C_LENGTHS], nominal[C_LENGTHS + 1], nominal[C_LENGTHS + 2]
    bx, by = nominal[C_BASE], nominal[C_BASE + 1]
    t1, t12, t123 = e0, e0 + e1, e0 + e1 + e2
    bodyx = bx + l1 * math.cos(t1) + l2 * math.cos(t12) + l3 * math.cos(t123)
    bodyy = by + l1 * math.sin(t1) + l2 * math.sin(t12) + l3 * math.sin(t123)
    c, s = math.cos(psi), math.sin(psi)
    px, py = x + c * bodyx - s * bodyy, y + s * bodyx + c * bodyy
    seen = math.atan2(py - nominal[C_VALVE_CENTRE + 1], px - nominal[C_VALVE_CENTRE])
    for i in range(3):
        state[S_MEASURED + i] = state[S_Q + i]
    # Python's float modulo (sign of the divisor), as numba implements it.
    state[S_MEASURED + 3] = qV + (seen - qV + math.pi) % (2.0 * math.pi) - math.pi


@njit(**_KW)
def plant_update(k, nominal, p, d, state):
    """The plant's kinematics and dynamics at its state ``state[S_Q:S_Q + 4]`` into ``d``,
    then its measurement (:func:`plant_measure`): one call per step.

    Returns the closure residual or a negative code.
    """
    if (k.shape[0] != C_SIZE or nominal.shape[0] != C_SIZE or p.shape[0] != P_SIZE
            or d.shape[0] != D_SIZE or state.shape[0] != S_SIZE):
        return BAD_SHAPE
    return _update(k, nominal, p, d, state)


@njit(**_KW)
def _update(k, nominal, p, d, state):
    """:func:`plant_update` without the shape checks (also the end of the plant's step
    in :func:`plant_advance` and :func:`loop_step`)."""
    closure = _kinematics(k, d, state[S_Q], state[S_Q + 1], state[S_Q + 2], state[S_Q + 3])
    if closure < 0.0:
        return closure
    _dynamics(k, d)
    _measure(nominal, p, d, state)
    return closure


@njit(**_KW)
def plant_measure(nominal, p, d, state):
    """The controller's view of ``q_u`` into ``state[S_MEASURED:S_MEASURED + 4]``, from
    the ``q_all`` in ``d``, the state and the last step's joint torques (backlash)."""
    if (nominal.shape[0] == C_SIZE and p.shape[0] == P_SIZE and d.shape[0] == D_SIZE
            and state.shape[0] == S_SIZE):
        _measure(nominal, p, d, state)


@njit(**_KW)
def _realize(t, t0, wrench, w0, commands, c0, has_commands, held, h0, dt, gain, g0,
             out_commands, o0, out_wrench, ow0):
    """ThrusterModel.realize on arrays: ``t[t0:]`` thruster constants, ``wrench[w0:w0+6]``,
    ``commands[c0:c0+8]`` (used when ``has_commands``), ``held[h0:h0+8]`` the previous
    held commands, overwritten with the new ones; ``gain[g0:g0+4]``. Writes the commands
    to ``out_commands[o0:o0+8]`` and the produced body wrench to
    ``out_wrench[ow0:ow0+6]`` (offsets rather than slices: a slice costs a reference
    count)."""
    if has_commands:
        for i in range(8):
            out_commands[o0 + i] = commands[c0 + i]
    else:
        fx, fy, fz = wrench[w0], wrench[w0 + 1], wrench[w0 + 2]
        mx, my, mz = wrench[w0 + 3], wrench[w0 + 4], wrench[w0 + 5]
        fz += t[t0 + T_BUOYANCY]
        for i in range(4):
            hp = t0 + T_HPINV + 3 * i
            vp = t0 + T_VPINV + 3 * i
            h = t[hp] * fx + t[hp + 1] * fy + t[hp + 2] * mz
            v = t[vp] * fz + t[vp + 1] * mx + t[vp + 2] * my
            if h < 0.0:
                h, v, sign = -h, -v, -1.0
            else:
                sign = 1.0
            out_commands[o0 + i] = sign * math.hypot(h, v)
            out_commands[o0 + 4 + i] = math.atan2(v, h)
    fmax, amax = t[t0 + T_MAX_THRUST], t[t0 + T_MAX_TILT]
    step = t[t0 + T_MAX_TILT_RATE] * dt
    radius = t[t0 + T_RADIUS]
    for i in range(6):
        out_wrench[ow0 + i] = 0.0
    for i in range(4):
        f = min(max(out_commands[o0 + i], -fmax), fmax)
        a = min(max(out_commands[o0 + 4 + i], -amax), amax)
        previous = held[h0 + 4 + i]
        a = min(max(a, previous - step), previous + step)
        held[h0 + i] = f
        held[h0 + 4 + i] = a
        f *= gain[g0 + i]
        h, v = f * math.cos(a), f * math.sin(a)
        sb, cb = t[t0 + T_SIN + i], t[t0 + T_COS + i]
        out_wrench[ow0 + 0] -= h * sb
        out_wrench[ow0 + 1] += h * cb
        out_wrench[ow0 + 5] += radius * h
        out_wrench[ow0 + 2] += v
        out_wrench[ow0 + 3] += radius * v * sb
        out_wrench[ow0 + 4] -= radius * v * cb
    out_wrench[ow0 + 2] -= t[t0 + T_BUOYANCY]


@njit(**_KW)
def realize(t, wrench, commands, has_commands, held, dt, gain, out_commands, out_wrench):
    """:meth:`models.thrusters.ThrusterModel.realize` compiled (the plant uses the same
    code inside :func:`plant_advance`); ``held`` (8) goes in as the previous held commands
    and comes out as the new ones. Shapes are the caller's to check."""
    _realize(t, 0, wrench, 0, commands, 0, has_commands, held, 0, dt, gain, 0,
             out_commands, 0, out_wrench, 0)


@njit(**_KW)
def _step(k, p, d, state, tau, t0, commands, has_commands):
    """One semi-implicit Euler step of the plant (models.plant.reference_step) under
    ``tau[t0:t0 + 12]`` on the ``Gamma``, ``M_u``, ``D_u`` in ``d``; state, held and
    applied efforts in ``state``, its working arrays in the state's scratch (offsets, not
    slices: no allocation, no reference count).

    Returns 0, or ``SOLVE_FALLBACK`` when ``M_u + h D_lin`` is not positive definite (the
    matrix and right-hand side are left in ``state`` for a general solve, the state is
    not advanced).
    """
    h = p[P_STEP]
    coulomb, per_load = p[P_FRICTION_COULOMB], p[P_FRICTION_LOAD]
    inv_stribeck = 1.0 / p[P_FRICTION_STRIBECK]
    delivered = S_SCRATCH        # (6,) joint torques after friction
    slope = S_SCRATCH + 6        # (6,) their slopes
    low = S_SCRATCH + 18         # (4, 4) row-major, the Cholesky factor
    change = S_SCRATCH + 34      # (4,) the velocity change
    for j in range(6):
        row = D_LAMBDA + 4 * (3 + j)  # G = Lambda[3:9]: joint speeds per unit q_u'
        speed = 0.0
        for i in range(4):
            speed += d[row + i] * state[S_QD + i]
        load = coulomb + per_load * abs(tau[t0 + 6 + j])
        slip = math.tanh(speed * inv_stribeck)
        state[delivered + j] = tau[t0 + 6 + j] - load * slip
        state[slope + j] = load * (1.0 - slip * slip) * inv_stribeck
    # The thrusters' wrench goes straight to the applied efforts' first six.
    _realize(p, T_OFFSET, tau, t0, commands, 0, has_commands, state, S_HELD, h, p, P_GAIN,
             state, S_COMMANDS, state, S_APPLIED)
    for i in range(6):
        state[S_APPLIED + 6 + i] = state[delivered + i]
        state[S_JOINT + i] = tau[t0 + 6 + i]
    # Current: the vehicle's drag acts on its velocity relative to the water.
    psi, qdV = state[S_Q + 2], state[S_QD + 3]
    c, s = math.cos(psi), math.sin(psi)
    vx, vy = p[P_CURRENT], p[P_CURRENT + 1]
    du, dv = p[P_DRAG], p[P_DRAG + 1]
    fx, fy = du * (c * vx + s * vy), dv * (-s * vx + c * vy)
    valve_coulomb = p[P_VALVE_COULOMB]
    viscous, stribeck = k[C_VALVE_VISCOUS], k[C_VALVE_STRIBECK]
    slip = math.tanh(qdV / stribeck)
    valve = valve_coulomb * slip + viscous * qdV
    extra = (c * fx - s * fy, s * fx + c * fy, 0.0, -valve)
    for i in range(4):
        gt = 0.0
        for r in range(12):
            gt += d[D_GAMMA + 4 * r + i] * state[S_APPLIED + r]
        dq = 0.0
        for j in range(4):
            dq += d[D_D + 4 * i + j] * state[S_QD + j]
        state[S_FORCE + i] = (gt - dq + extra[i]) * h
    # Slopes of the friction laws for the semi-implicit step: D_u + G^T diag(slope) G,
    # kept in the state (row-major) for the fallback solve.
    for i in range(4):
        for j in range(4):
            lin = 0.0
            for r in range(6):
                row = D_LAMBDA + 4 * (3 + r)
                lin += (d[row + i] * state[slope + r]) * d[row + j]
            state[S_STIFF + 4 * i + j] = d[D_D + 4 * i + j] + lin
    sech2 = 1.0 - slip * slip
    state[S_STIFF + 15] += valve_coulomb * sech2 / stribeck + viscous
    for i in range(16):
        state[S_STIFF + i] = state[S_STIFF + i] * h + d[D_M + i]
    # Cholesky of the symmetric positive definite 4 x 4 (lower triangle), then the two
    # triangular solves.
    for i in range(16):
        state[low + i] = 0.0
    for j in range(4):
        pivot = state[S_STIFF + 5 * j]
        for m in range(j):
            pivot -= state[low + 4 * j + m] * state[low + 4 * j + m]
        if not pivot > 0.0:  # also NaN
            return SOLVE_FALLBACK
        root = math.sqrt(pivot)
        state[low + 5 * j] = root
        for i in range(j + 1, 4):
            value = state[S_STIFF + 4 * i + j]
            for m in range(j):
                value -= state[low + 4 * i + m] * state[low + 4 * j + m]
            state[low + 4 * i + j] = value / root
    for i in range(4):
        value = state[S_FORCE + i]
        for m in range(i):
            value -= state[low + 4 * i + m] * state[change + m]
        state[change + i] = value / state[low + 5 * i]
    for i in range(3, -1, -1):
        value = state[change + i]
        for m in range(i + 1, 4):
            value -= state[low + 4 * m + i] * state[change + m]
        state[change + i] = value / state[low + 5 * i]
    for i in range(4):
        state[S_QD + i] += state[change + i]
        state[S_Q + i] += h * state[S_QD + i]
    return 0



STEP_BAD_SHAPE = -20.0
STEP_SOLVE_FALLBACK = -21.0


@njit(**_KW)
def plant_advance(k, nominal, p, d, state, tau, commands, has_commands):
    """A plant step (:func:`_step`), then :func:`plant_update` at the new state: the next
    control step's kinematics, dynamics and measurement come with this call.

    Returns what :func:`plant_update` returns (the closure, or a negative kinematics
    code for the caller to raise when the next step asks for it), ``STEP_BAD_SHAPE``
    for inputs of the wrong shape, or ``STEP_SOLVE_FALLBACK`` when the step's matrix was
    not positive definite (nothing advanced: the caller solves and updates).
    """
    if (k.shape[0] != C_SIZE or nominal.shape[0] != C_SIZE or p.shape[0] != P_SIZE
            or d.shape[0] != D_SIZE or state.shape[0] != S_SIZE or tau.shape[0] != 12
            or (has_commands and commands.shape[0] != 8)):
        return STEP_BAD_SHAPE
    if _step(k, p, d, state, tau, 0, commands, has_commands) != 0:
        return STEP_SOLVE_FALLBACK
    return _update(k, nominal, p, d, state)


@njit(**_KW)
def _check(state, desired, limit_position, limit_angle):
    """:func:`plant_check` without the shape checks."""
    for i in range(8):
        if not math.isfinite(state[S_Q + i]):  # q_u then q_u' (adjacent)
            return 1
    if max(abs(state[S_Q] - desired[0]), abs(state[S_Q + 1] - desired[1])) > limit_position:
        return 2
    if max(abs(state[S_Q + 2] - desired[2]), abs(state[S_Q + 3] - desired[3])) > limit_angle:
        return 3
    return 0


@njit(**_KW)
def plant_check(state, desired, limit_position, limit_angle):
    """Divergence test of the plant's state against ``desired`` (4,): 0 fine, 1 not
    finite, 2 a position error above ``limit_position`` (m), 3 an angle error above
    ``limit_angle`` (rad), -1 a wrong shape (models.plant.reference_check)."""
    if state.shape[0] != S_SIZE or desired.shape[0] != 4:
        return -1
    return _check(state, desired, limit_position, limit_angle)


# -- the closed loop's step (models.simulation.simulate) ----------------------------------
# Layout of a run's record: one row per control step, the series of SimulationResult
# (and the desired path, written before the run).
R_Q = 0             # (4,) the plant's q_u
R_QD = 4            # (4,) q_u'
R_Q_ALL = 8         # (10,) the plant's q_all
R_MEASURED = 18     # the controller's valve angle
R_U = 19            # (4,) the demand
R_TAU = 23          # (12,) the allocation
R_APPLIED = 35      # (12,) what reached the plant
R_COMMANDS = 47     # (8,) thruster commands
R_ALLOC_TIME = 55   # s, the allocator call
R_RESIDUAL = 56     # the allocation's max |A tau - b|
R_BOUND = 57        # its bound violation
R_UNMET = 58        # (4,) b - A tau
R_CLOSURE = 62      # the plant's closure residual
R_DESIRED = 63      # (12,) desired q_u, q_u', q_u'' (written before the run)
R_SIZE = 75

# Layout of the loop's constants: the plant's model, the controller's, the plant's
# parameters (a thruster fault changes them: the caller makes them anew).
L_PLANT = 0
L_NOMINAL = C_SIZE
L_PARAMETERS = 2 * C_SIZE
L_SIZE = 2 * C_SIZE + P_SIZE

# Layout of the loop's work array: the next problem's A and b, the closures, settings.
W_U = 0                 # (4,) the controller's demand u of the next step: b
W_A = 4                 # (4, 12) row-major, Gamma^T of the controller's model: A
W_CLOSURE = 52          # the plant's closure at its current state
W_DEMAND_CLOSURE = 53   # the controller's (nominal model at the measured q_u)
W_LIMIT_POSITION = 54   # m, simulation.diverged_position
W_LIMIT_ANGLE = 55      # rad
W_FEEDFORWARD = 56      # 1.0: the valve friction feed-forward on
W_JOINT_FAULT = 57      # index in tau of a failed joint, -1 for none
W_JOINT_VALUE = 58      # what it delivers (N m)
W_KP = 59               # (4,)
W_KD = 63               # (4,)
W_STEP = 67             # the step the next call records (each call advances it)
W_APPLIED = 68          # (12,) scratch: the efforts the plant's step is given
W_SIZE = 80

# Return codes of loop_step (0: the next step's A and b are in the work array).
LOOP_LAST = 1.0             # the last row: recorded, nothing advanced
LOOP_BAD_SHAPE = -30.0      # nothing recorded or advanced
LOOP_SOLVE_FALLBACK = -31.0  # recorded; M_u + h D_lin not positive definite: see _step
LOOP_DIVERGED = -32.0       # advanced; plant_check refused the new state
LOOP_PLANT_REFUSED = -33.0  # advanced; the plant's kinematics refused it (W_CLOSURE)
LOOP_DEMAND_REFUSED = -34.0  # advanced; the controller's kinematics refused the measure


@njit(**_KW)
def loop_step(constants, d, state, dc, work, record, tau, commands, alloc_time, residual,
              bound):
    """One control step of the closed loop after its allocation: what
    ``models.simulation.simulate`` did in Python around ``allocate``, in one call.

    Records row ``step = work[W_STEP]`` of ``record`` (``R_*``: the plant's state and
    configuration, the measure, the demand ``work[W_U:]``, ``tau``, ``b - A tau``,
    ``alloc_time``, ``residual``, ``bound``, the plant's closure ``work[W_CLOSURE]``) and
    advances ``work[W_STEP]``; then, unless it was the last row, the plant's step under
    ``tau`` (:func:`plant_advance` on the plant's model and parameters in ``constants``,
    ``L_*``: a failed joint ``work[W_JOINT_FAULT]`` delivers ``work[W_JOINT_VALUE]``;
    ``commands`` (8,) the thruster commands, or empty for none), its divergence test
    against the desired ``q_u`` of the next row (:func:`plant_check`) and the
    controller's demand at the new measure (:func:`demand` on the nominal model, into
    ``dc``, desired ``record[step + 1, R_DESIRED:]``), whose ``u`` and ``Gamma^T`` go to
    ``work[W_U:]``, ``work[W_A:]``. The same operations in the same order as those
    kernels.

    Returns 0, ``LOOP_LAST``, or a ``LOOP_*`` code (negative) for the caller to finish
    the step in Python, which raises the error of the reference.
    """
    T = record.shape[0]
    step = int(work[W_STEP]) if work.shape[0] == W_SIZE else -1
    has_commands = commands.shape[0] == 8
    if (constants.shape[0] != L_SIZE or d.shape[0] != D_SIZE or state.shape[0] != S_SIZE
            or dc.shape[0] != D_SIZE or work.shape[0] != W_SIZE or record.shape[1] != R_SIZE
            or not 0 <= step < T or tau.shape[0] != 12
            or not (has_commands or commands.shape[0] == 0)):
        return LOOP_BAD_SHAPE
    k = constants[L_PLANT:L_PLANT + C_SIZE]
    nominal = constants[L_NOMINAL:L_NOMINAL + C_SIZE]
    p = constants[L_PARAMETERS:L_PARAMETERS + P_SIZE]
    # Indices, not slices, below: a slice (a view) costs a reference count each way.
    for i in range(4):
        record[step, R_Q + i] = state[S_Q + i]
        record[step, R_QD + i] = state[S_QD + i]
        record[step, R_U + i] = work[W_U + i]
    for i in range(10):
        record[step, R_Q_ALL + i] = d[D_Q_ALL + i]
    record[step, R_MEASURED] = state[S_MEASURED + 3]
    for i in range(12):
        record[step, R_TAU + i] = tau[i]
    record[step, R_ALLOC_TIME] = alloc_time
    record[step, R_RESIDUAL] = residual
    record[step, R_BOUND] = bound
    for i in range(4):
        achieved = 0.0
        for r in range(12):
            achieved += work[W_A + 12 * i + r] * tau[r]
        record[step, R_UNMET + i] = work[W_U + i] - achieved
    record[step, R_CLOSURE] = work[W_CLOSURE]
    work[W_STEP] = step + 1
    if step + 1 == T:
        return LOOP_LAST
    for i in range(12):  # what the plant's step is given: tau, or a failed joint's value
        work[W_APPLIED + i] = tau[i]
    joint = int(work[W_JOINT_FAULT])
    if joint >= 0:
        work[W_APPLIED + joint] = work[W_JOINT_VALUE]
    code = _step(k, p, d, state, work, W_APPLIED, commands, has_commands)
    for i in range(8):
        record[step, R_COMMANDS + i] = state[S_COMMANDS + i]
    for i in range(12):
        record[step, R_APPLIED + i] = state[S_APPLIED + i]
    if code != 0:
        return LOOP_SOLVE_FALLBACK
    closure = _update(k, nominal, p, d, state)
    work[W_CLOSURE] = closure
    # plant_check's test (_check) against the next row's desired q_u.
    n = step + 1
    for i in range(8):
        if not math.isfinite(state[S_Q + i]):
            return LOOP_DIVERGED
    if max(abs(state[S_Q] - record[n, R_DESIRED]),
           abs(state[S_Q + 1] - record[n, R_DESIRED + 1])) > work[W_LIMIT_POSITION]:
        return LOOP_DIVERGED
    if max(abs(state[S_Q + 2] - record[n, R_DESIRED + 2]),
           abs(state[S_Q + 3] - record[n, R_DESIRED + 3])) > work[W_LIMIT_ANGLE]:
        return LOOP_DIVERGED
    if closure < 0.0:
        return LOOP_PLANT_REFUSED
    # The controller's demand (_demand) at the measure, q = state[S_MEASURED:],
    # q' = state[S_QD:], desired q, q', q'' the next row's.
    closure = _kinematics(nominal, dc, state[S_MEASURED], state[S_MEASURED + 1],
                          state[S_MEASURED + 2], state[S_MEASURED + 3])
    work[W_DEMAND_CLOSURE] = closure
    if closure < 0.0:
        return LOOP_DEMAND_REFUSED
    _dynamics(nominal, dc)
    q, qd, des = S_MEASURED, S_QD, R_DESIRED
    acceleration = (
        record[n, des + 8] + work[W_KD] * (record[n, des + 4] - state[qd])
        + work[W_KP] * (record[n, des] - state[q]),
        record[n, des + 9] + work[W_KD + 1] * (record[n, des + 5] - state[qd + 1])
        + work[W_KP + 1] * (record[n, des + 1] - state[q + 1]),
        record[n, des + 10] + work[W_KD + 2] * (record[n, des + 6] - state[qd + 2])
        + work[W_KP + 2] * (record[n, des + 2] - state[q + 2]),
        record[n, des + 11] + work[W_KD + 3] * (record[n, des + 7] - state[qd + 3])
        + work[W_KP + 3] * (record[n, des + 3] - state[q + 3]))
    for i in range(4):
        ma = 0.0
        dq = 0.0
        for j in range(4):
            ma += dc[D_M + 4 * i + j] * acceleration[j]
            dq += dc[D_D + 4 * i + j] * state[qd + j]
        work[W_U + i] = ma + dq
    if work[W_FEEDFORWARD] != 0.0:
        v = state[qd + 3]
        work[W_U + 3] += (nominal[C_VALVE_COULOMB] * math.tanh(v / nominal[C_VALVE_STRIBECK])
                          + nominal[C_VALVE_VISCOUS] * v)
    for i in range(4):
        for r in range(12):
            work[W_A + 12 * i + r] = dc[D_GAMMA + 4 * r + i]
    return 0


@njit(**_KW)
def _path_direction(k, d, q, out):
    """``dq_u/dqV = H^-1 e4 / (e4^T H^-1 e4)``, ``H = Gamma^T Gamma``, at ``q`` (4) into
    ``out`` (models.trajectory.path_direction). Returns 0, a negative kinematics code, or
    1 when ``H`` is not positive definite."""
    code = _kinematics(k, d, q[0], q[1], q[2], q[3])
    if code < 0.0:
        return code
    H = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            total = 0.0
            for r in range(12):
                total += d[D_GAMMA + 4 * r + i] * d[D_GAMMA + 4 * r + j]
            H[i, j] = total
    # Cholesky of H, then H x = e4 by two triangular solves.
    low = np.zeros((4, 4))
    for j in range(4):
        pivot = H[j, j]
        for m in range(j):
            pivot -= low[j, m] * low[j, m]
        if not pivot > 0.0:
            return 1.0
        root = math.sqrt(pivot)
        low[j, j] = root
        for i in range(j + 1, 4):
            value = H[i, j]
            for m in range(j):
                value -= low[i, m] * low[j, m]
            low[i, j] = value / root
    for i in range(4):
        value = 1.0 if i == 3 else 0.0
        for m in range(i):
            value -= low[i, m] * out[m]
        out[i] = value / low[i, i]
    for i in range(3, -1, -1):
        value = out[i]
        for m in range(i + 1, 4):
            value -= low[m, i] * out[m]
        out[i] = value / low[i, i]
    last = out[3]
    for i in range(4):
        out[i] = out[i] / last
    return 0.0


@njit(**_KW)
def minimum_norm_path(k, d, q_start, turn, path):
    """RK4 of the minimum-norm path over the valve angle (models.trajectory
    .minimum_norm_path): ``path`` (steps + 1, 4) receives the points from ``q_start`` (4)
    over ``turn`` (rad). Returns 0, or the failing step's index plus 1, negated (the
    caller reruns the reference to raise its error)."""
    steps = path.shape[0] - 1
    if k.shape[0] != C_SIZE or d.shape[0] != D_SIZE or q_start.shape[0] != 4 or steps < 1:
        return -1
    h = turn / steps
    q = np.empty(4)
    stage = np.empty(4)
    k1, k2, k3, k4 = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    for i in range(4):
        q[i] = q_start[i]
        path[0, i] = q[i]
    for n in range(steps):
        if _path_direction(k, d, q, k1) != 0.0:
            return -(n + 1)
        for i in range(4):
            stage[i] = q[i] + 0.5 * h * k1[i]
        if _path_direction(k, d, stage, k2) != 0.0:
            return -(n + 1)
        for i in range(4):
            stage[i] = q[i] + 0.5 * h * k2[i]
        if _path_direction(k, d, stage, k3) != 0.0:
            return -(n + 1)
        for i in range(4):
            stage[i] = q[i] + h * k3[i]
        if _path_direction(k, d, stage, k4) != 0.0:
            return -(n + 1)
        for i in range(4):
            q[i] = q[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            path[n + 1, i] = q[i]
    return 0

# The signature of every kernel: compiled (or loaded from the disk cache) by load().
SIGNATURES = {
    kinematics: _F8(_RO, _RW, _F8, _F8, _F8, _F8),
    dynamics: types.void(_RO, _RW),
    demand: _F8(_RO, _RW, _RO, _RO, _RO, _RO, _RO, _RO, _RO, types.boolean, _RW),
    plant_update: _F8(_RO, _RO, _RO, _RW, _RW),
    plant_measure: types.void(_RO, _RO, _RO, _RW),
    realize: types.void(_RO, _RO, _RO, types.boolean, _RW, _F8, _RO, _RW, _RW),
    plant_advance: _F8(_RO, _RO, _RO, _RW, _RW, _RO, _RO, types.boolean),
    plant_check: types.int64(_RO, _RO, _F8, _F8),
    loop_step: _F8(_RO, _RW, _RW, _RW, _RW, types.Array(_F8, 2, "C"), _RO, _RO, _F8, _F8,
                   _F8),
    minimum_norm_path: types.int64(_RO, _RW, _RO, _F8, types.Array(_F8, 2, "C")),
}

_loaded = False


def entry_point(kernel):
    """The compiled function behind ``kernel`` for its signature (:data:`SIGNATURES`),
    loaded: callable without numba's dispatch, which resolves every argument's type on
    every call (about 0.4 us of :func:`loop_step`'s eleven). The caller must pass
    exactly the signature's types (float64 arrays of those dimensions: nothing checks
    them); ``kernel`` itself if this numba does not expose the entry point."""
    load()
    try:
        return kernel.overloads[SIGNATURES[kernel].args].entry_point
    except (AttributeError, KeyError):  # another numba: the checked way
        return kernel


def load() -> None:
    """Compile every kernel for its one signature (or load it from numba's disk cache),
    then forbid further compilation. Idempotent; :class:`models.model.UvmsModel` calls it
    on construction, so that no run compiles in its loop.

    Costs 0.03 s per process from the cache once numba is initialised (0.18 s in a
    process where nothing has used numba yet); the first process after an install or a
    change of this file compiles, about 10 s. Forked workers inherit loaded kernels.
    """
    global _loaded
    if _loaded:
        return
    for kernel, signature in SIGNATURES.items():
        kernel.compile(signature)
        # A call with other argument types now raises TypeError instead of compiling
        # (mid-run) a second specialisation.
        kernel.disable_compile()
    _loaded = True
