"""Errors of the UVMS model: all are :class:`ValueError` subclasses."""

from __future__ import annotations


class ModelError(ValueError):
    """Base class of every error raised by :mod:`models`."""


class ParameterError(ModelError):
    """A parameter file or override has a missing, unknown or invalid key."""


class ConfigurationError(ModelError):
    """A configuration the kinematics cannot handle (outside the workspace, singular)."""


class WorkspaceError(ConfigurationError):
    """A tool target lies outside an arm's reachable workspace."""


class SingularityError(ConfigurationError):
    """An arm is at (or too close to) a singular configuration."""


class DivergenceError(ModelError):
    """A simulation run diverged (non-finite state or error beyond the limits)."""
