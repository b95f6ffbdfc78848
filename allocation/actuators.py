"""Nonlinear actuator models that the CasADi NLP allocator can plug in.

The generalized problem treats every component of ``tau`` as a free variable. Real
thrusters are commanded otherwise (per thruster a magnitude and a tilt angle), and
their limits are nonlinear. An :class:`ActuatorModel` maps its own command vector to
some components of ``tau`` (``indices``), symbolically in CasADi, so that
:class:`allocation.nlp.NlpAllocator` can optimise commands and the remaining
components of ``tau`` in one problem:

    minimise    sum_i cost_i tau_i^2 + command_cost(v)
    subject to  A tau = b,  lower <= tau <= upper,
                tau[indices] = effort(v),
                command_lower <= v <= command_upper,
                g_lower <= constraints(v, v_previous, dt) <= g_upper

``v_previous`` is the command of the allocator's previous call and ``dt`` (seconds) the
time since it (the allocator's ``dt`` option), for rate limits such as
``|alpha - alpha_previous| / dt <= rate``; both are NLP parameters, so the problem is
built once per shape.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ActuatorModel(Protocol):
    """What the NLP allocator needs of a nonlinear actuator group.

    Attributes
    ----------
    indices : tuple of int
        Components of ``tau`` this group produces, in the order ``effort`` returns them.
    command_names : tuple of str
        One name per command (``n_commands = len(command_names)``).
    command_lower, command_upper : ndarray, shape (n_commands,)
        Box on the commands (may be infinite).
    """

    indices: tuple[int, ...]
    command_names: tuple[str, ...]
    command_lower: np.ndarray
    command_upper: np.ndarray

    def effort(self, commands):
        """CasADi expression, shape (len(indices), 1): the efforts produced by ``commands``."""

    def constraints(self, commands, previous_commands, dt):
        """Extra constraints ``(g, g_lower, g_upper)``: a CasADi column and two arrays.

        ``previous_commands`` (column) and ``dt`` (scalar, seconds) are CasADi parameters.

        Return an empty column and empty arrays when there are none.
        """

    def command_cost(self, commands):
        """A small CasADi scalar that makes the optimal commands unique (tie-break)."""

    def initial_commands(self) -> np.ndarray:
        """Commands to start from, shape (n_commands,): also ``v_previous`` at the first call."""
