"""Seeded random allocation problems shaped like the UVMS one.

Twelve actuators, four equalities: ``A = Gamma^T`` with unit vehicle columns for
``Fx, Fy, Mz`` (x, y, psi), zero columns for ``Fz, Mx, My`` (held by the grasps) and
dense arm columns; cost 1 on the six joints, 0 on the vehicle; symmetric bounds with
derated joints. The shape constants live in ``data/problems.toml``.
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources

import numpy as np

from allocation import AllocationProblem


@cache
def problem_shape() -> dict:
    """The parsed ``benchmarks/data/problems.toml``."""
    return tomllib.loads(resources.files("benchmarks").joinpath("data/problems.toml").read_text())


def uvms_like_problems(count: int, seed: int = 0) -> list[AllocationProblem]:
    """``count`` seeded problems, the same for the same ``seed`` on every machine."""
    shape = problem_shape()
    rng = np.random.default_rng(seed)
    base_upper = np.array(shape["upper"])
    problems = []
    for _ in range(count):
        A = np.zeros((4, 12))
        A[0, 0] = A[1, 1] = A[2, 5] = 1.0
        A[:, 6:] = rng.normal(scale=shape["arm_row_scale"], size=(4, 6))
        upper = base_upper.copy()
        upper[6:] *= rng.uniform(shape["joint_derate_min"], 1.0, size=6)
        b = np.empty(4)
        b[:3] = rng.normal(scale=shape["vehicle_demand_std"])
        valve_capacity = np.abs(A[3, 6:]) @ upper[6:]
        b[3] = rng.uniform(-1.0, 1.0) * shape["valve_load_max"] * valve_capacity
        problems.append(AllocationProblem(A, b, shape["cost"], -upper, upper, shape["names"]))
    return problems
