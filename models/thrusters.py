"""Four tilting thrusters in X configuration (DESIGN section 4, [chosen] geometry).

Thruster ``i`` sits at ``r_i = R (cos b_i, sin b_i, 0)`` in the body frame and pushes
``f_i`` (N, signed: the propeller reverses) along ``cos(alpha_i) t_i + sin(alpha_i) e_z``
with the tangential ``t_i = (-sin b_i, cos b_i, 0)``. With ``h_i = f_i cos alpha_i``
(horizontal) and ``v_i = f_i sin alpha_i`` (vertical) the body wrench is::

    Fx = -sum h_i sin b_i    Fy = sum h_i cos b_i    Mz = R sum h_i
    Fz =  sum v_i - offset   Mx = R sum v_i sin b_i  My = -R sum v_i cos b_i

``offset`` is the optional buoyancy offset: vertical thrust the thrusters must add
before any ``Fz`` is left for the task. Commands are ``[f_1..f_4, alpha_1..alpha_4]``.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels
from .params import Params, load_params

COMMAND_NAMES: tuple[str, ...] = ("f1", "f2", "f3", "f4", "alpha1", "alpha2", "alpha3", "alpha4")


class ThrusterModel:
    """Numpy thruster model: commands -> wrench, wrench -> least-norm commands, limits.

    Parameters
    ----------
    params : Params, optional

    Attributes
    ----------
    max_thrust : float
        Per-thruster limit ``|f_i|`` (N); ``h_i^2 + v_i^2 <= max_thrust^2``.
    max_tilt : float
        ``|alpha_i|`` limit (rad).
    max_tilt_rate : float
        ``|alpha_i'|`` limit (rad/s).
    buoyancy_offset : float
        N, see the module docstring.
    horizontal, vertical : ndarray, shape (3, 4)
        ``[Fx, Fy, Mz] = horizontal @ h`` and ``[Fz + offset, Mx, My] = vertical @ v``.
    kernel_constants : ndarray, shape (37,), read-only
        The constants of :meth:`realize` packed for the compiled plant step (layout
        ``models.kernels.T_*``).
    """

    def __init__(self, params: Params | None = None) -> None:
        p = load_params(params)
        angles = np.radians(np.array(p["thrusters.arm_angles_deg"], dtype=float))
        radius = float(p["thrusters.radius"])
        sb, cb = np.sin(angles), np.cos(angles)
        self.radius = radius
        self.arm_angles = angles
        self.max_thrust = float(p["thrusters.max_thrust"])
        self.max_tilt = math.radians(p["thrusters.max_tilt_deg"])
        self.max_tilt_rate = math.radians(p["thrusters.max_tilt_rate_deg_per_s"])
        self.buoyancy_offset = float(p["thrusters.buoyancy_offset"])
        self.command_cost_weight = float(p["thrusters.command_cost"])
        self.horizontal = np.array([-sb, cb, radius * np.ones(4)])
        self.vertical = np.array([np.ones(4), radius * sb, -radius * cb])
        # Least-norm inverses of the two groups (full row rank in X configuration).
        self._horizontal_pinv = np.linalg.pinv(self.horizontal)
        self._vertical_pinv = np.linalg.pinv(self.vertical)
        for matrix in (self.horizontal, self.vertical, self._horizontal_pinv, self._vertical_pinv):
            matrix.setflags(write=False)
        # Plain-float copies for the scalar reference path (realize), and everything
        # realize needs in one array for the compiled one.
        self._hp = tuple(map(tuple, self._horizontal_pinv.tolist()))
        self._vp = tuple(map(tuple, self._vertical_pinv.tolist()))
        self._sb, self._cb = tuple(sb.tolist()), tuple(cb.tolist())
        self._fault_pinv: dict[tuple[bool, ...], tuple[np.ndarray, np.ndarray]] = {}
        k = np.zeros(kernels.T_SIZE)
        k[kernels.T_HPINV:kernels.T_HPINV + 12] = self._horizontal_pinv.ravel()
        k[kernels.T_VPINV:kernels.T_VPINV + 12] = self._vertical_pinv.ravel()
        k[kernels.T_SIN:kernels.T_SIN + 4] = sb
        k[kernels.T_COS:kernels.T_COS + 4] = cb
        k[kernels.T_RADIUS] = radius
        k[kernels.T_MAX_THRUST] = self.max_thrust
        k[kernels.T_MAX_TILT] = self.max_tilt
        k[kernels.T_MAX_TILT_RATE] = self.max_tilt_rate
        k[kernels.T_BUOYANCY] = self.buoyancy_offset
        k.setflags(write=False)
        self.kernel_constants = k

    def wrench_box(self, alive=None) -> tuple[np.ndarray, np.ndarray]:
        """Outer box of the body wrench over ``|f_i| <= max_thrust``: ``(lower, upper)``, each (6,).

        Order ``[Fx, Fy, Fz, Mx, My, Mz]``. For ``Fx``, ``Fy`` the bound is
        ``4 max_thrust sin 45 deg`` = 145.6 N in X configuration [paper]; ``Fz`` is shifted
        by the buoyancy offset. An outer approximation: each component alone is reachable,
        not every combination. ``alive`` (4 bools, default all): the box of the working
        thrusters only (a dead thruster contributes nothing), e.g. 109.2 N on ``Fx``
        with three.
        """
        fmax = self.max_thrust
        mask = self._alive(alive).astype(float)
        reach = fmax * np.concatenate([np.abs(self.horizontal[:2]) @ mask,
                                       np.abs(self.vertical) @ mask,
                                       [np.abs(self.horizontal[2]) @ mask]])
        lower, upper = -reach, reach.copy()
        lower[2] -= self.buoyancy_offset
        upper[2] -= self.buoyancy_offset
        return lower, upper

    @staticmethod
    def _alive(alive) -> np.ndarray:
        if alive is None:
            return np.ones(4, dtype=bool)
        mask = np.asarray(alive, dtype=bool)
        if mask.shape != (4,):
            raise ValueError(f"alive must be 4 booleans (one per thruster), got {alive!r}")
        return mask

    def wrench(self, commands: np.ndarray) -> np.ndarray:
        """Body wrench ``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N m) of commands, shape (8,) or (T, 8)."""
        commands = np.asarray(commands, dtype=float)
        f, alpha = commands[..., :4], commands[..., 4:]
        h, v = f * np.cos(alpha), f * np.sin(alpha)
        horizontal = h @ self.horizontal.T
        vertical = v @ self.vertical.T
        vertical[..., 0] -= self.buoyancy_offset
        return np.stack([horizontal[..., 0], horizontal[..., 1], vertical[..., 0],
                         vertical[..., 1], vertical[..., 2], horizontal[..., 2]], axis=-1)

    def commands(self, wrench: np.ndarray, alive=None) -> np.ndarray:
        """Least-norm commands for a body wrench, shape (6,) or (T, 6) -> (8,) or (T, 8).

        Horizontal and vertical thrust components are each the least-norm solution of
        their three equations; then ``f_i = +-hypot(h_i, v_i)`` with the sign of ``h_i``
        and ``alpha_i = atan(v_i / h_i)`` in ``[-90, 90]`` deg. Limits are not applied
        (see :meth:`saturate`). ``alive`` (4 bools, default all): the least-norm
        commands of the working thrusters only, zero on the dead ones (three thrusters
        of the X still span all six components, each group exactly).
        """
        wrench = np.asarray(wrench, dtype=float)
        mask = self._alive(alive)
        if mask.all():
            horizontal_pinv, vertical_pinv = self._horizontal_pinv, self._vertical_pinv
        else:
            key = tuple(mask.tolist())
            cached = self._fault_pinv.get(key)
            if cached is None:   # once per set of working thrusters (a fault), not per step
                cached = (np.zeros((4, 3)), np.zeros((4, 3)))
                cached[0][mask] = np.linalg.pinv(self.horizontal[:, mask])
                cached[1][mask] = np.linalg.pinv(self.vertical[:, mask])
                self._fault_pinv[key] = cached
            horizontal_pinv, vertical_pinv = cached
        h = wrench[..., [0, 1, 5]] @ horizontal_pinv.T
        vertical = wrench[..., [2, 3, 4]].copy()
        vertical[..., 0] += self.buoyancy_offset
        v = vertical @ vertical_pinv.T
        sign = np.where(h < 0.0, -1.0, 1.0)
        return np.concatenate([sign * np.hypot(h, v), np.arctan2(sign * v, sign * h)], axis=-1)

    def realize(self, wrench: list[float] | None, commands: list[float] | None,
                previous: list[float], dt: float, gain: tuple[float, ...]
                ) -> tuple[list[float], list[float], list[float]]:
        """One plant step of the thrusters, in plain floats (the reference of the compiled
        step, :func:`models.kernels.realize`, which the plant runs).

        Parameters
        ----------
        wrench : list of 6 floats or None
            Allocated body wrench; its least-norm commands are used when ``commands`` is None.
        commands : list of 8 floats or None
            Commands as an allocator gave them.
        previous : list of 8 floats
            The commands held at the last step (tilt-rate limit).
        dt : float
            Step (s).
        gain : tuple of 4 floats
            Thrust multiplier per thruster (gain error).

        Returns
        -------
        commanded, held, produced : lists
            The commands (8), after limits and tilt rate (8), and the body wrench they
            produce with the gain error (6).
        """
        if commands is None:
            fx, fy, fz, mx, my, mz = wrench
            fz += self.buoyancy_offset
            commands = [0.0] * 8
            for i in range(4):
                hp, vp = self._hp[i], self._vp[i]
                h = hp[0] * fx + hp[1] * fy + hp[2] * mz
                v = vp[0] * fz + vp[1] * mx + vp[2] * my
                if h < 0.0:
                    h, v, sign = -h, -v, -1.0
                else:
                    sign = 1.0
                commands[i] = sign * math.hypot(h, v)
                commands[4 + i] = math.atan2(v, h)
        fmax, amax, step = self.max_thrust, self.max_tilt, self.max_tilt_rate * dt
        held = [0.0] * 8
        out = [0.0] * 6
        radius = self.radius
        for i in range(4):
            f = min(max(commands[i], -fmax), fmax)
            a = min(max(commands[4 + i], -amax), amax)
            a = min(max(a, previous[4 + i] - step), previous[4 + i] + step)
            held[i], held[4 + i] = f, a
            f *= gain[i]
            h, v = f * math.cos(a), f * math.sin(a)
            sb, cb = self._sb[i], self._cb[i]
            out[0] -= h * sb
            out[1] += h * cb
            out[5] += radius * h
            out[2] += v
            out[3] += radius * v * sb
            out[4] -= radius * v * cb
        out[2] -= self.buoyancy_offset
        return list(commands), held, out

    def saturate(self, commands: np.ndarray, previous: np.ndarray | None = None,
                 dt: float | None = None) -> np.ndarray:
        """Commands clipped to the thrust and tilt limits, and the tilt rate from ``previous``."""
        commands = np.array(commands, dtype=float)
        commands[..., :4] = np.clip(commands[..., :4], -self.max_thrust, self.max_thrust)
        alpha = np.clip(commands[..., 4:], -self.max_tilt, self.max_tilt)
        if previous is not None and dt is not None:
            step = self.max_tilt_rate * dt
            alpha = np.clip(alpha, previous[..., 4:] - step, previous[..., 4:] + step)
        commands[..., 4:] = alpha
        return commands


class ThrusterActuatorModel:
    """The thrusters as an :class:`allocation.actuators.ActuatorModel` for ``nlp:ipopt``.

    The NLP allocator optimises the eight commands together with the joint torques;
    the commands produce ``tau[0:6]`` exactly through the nonlinear map of the module
    docstring, within ``|f_i| <= max_thrust``, ``|alpha_i| <= max_tilt`` and the tilt
    rate ``|alpha_i - alpha_i,previous| / dt <= max_tilt_rate``.

    The time between calls is the allocator's ``dt`` option (``make_allocator("nlp:ipopt",
    actuator_model=..., dt=plant_step)``), handed to :meth:`constraints` by the NLP.

    Parameters
    ----------
    params : Params, optional
    """

    def __init__(self, params: Params | None = None) -> None:
        self.thrusters = ThrusterModel(params)
        t = self.thrusters
        self.indices: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
        self.command_names: tuple[str, ...] = COMMAND_NAMES
        self.command_lower = np.array([-t.max_thrust] * 4 + [-t.max_tilt] * 4)
        self.command_upper = np.array([t.max_thrust] * 4 + [t.max_tilt] * 4)

    def effort(self, commands):
        """CasADi column (6, 1): body wrench ``[Fx, Fy, Fz, Mx, My, Mz]`` of ``commands``."""
        import casadi as ca

        t = self.thrusters
        f, alpha = commands[0:4], commands[4:8]
        h = f * ca.cos(alpha)
        v = f * ca.sin(alpha)
        horizontal = ca.mtimes(ca.DM(t.horizontal), h)
        vertical = ca.mtimes(ca.DM(t.vertical), v)
        return ca.vertcat(horizontal[0], horizontal[1], vertical[0] - t.buoyancy_offset,
                          vertical[1], vertical[2], horizontal[2])

    def constraints(self, commands, previous_commands, dt):
        """Tilt-rate limits: ``(alpha - alpha_previous) / dt`` within ``+-max_tilt_rate``.

        ``dt`` is the allocator's (a CasADi parameter); dividing by it, rather than
        multiplying the rate, keeps the constraint finite when rate limits are off
        (``dt = inf``).
        """
        rate = self.thrusters.max_tilt_rate
        g = (commands[4:8] - previous_commands[4:8]) / dt
        return g, np.full(4, -rate), np.full(4, rate)

    def command_cost(self, commands):
        """``command_cost * sum(commands^2)``: a small tie-break for unique commands."""
        import casadi as ca

        return self.thrusters.command_cost_weight * ca.sumsqr(commands)

    def initial_commands(self) -> np.ndarray:
        """Least-norm commands of a zero task wrench (hovering against the offset)."""
        return self.thrusters.commands(np.zeros(6))
