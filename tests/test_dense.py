"""allocation.dense: the shared Cholesky kernels against numpy, and the freshness check
that recompiles the kernels of the files calling them."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest

from allocation import dense, nlp_newton
from allocation.realtime import cgi, fxp, wls


@pytest.mark.parametrize("m", [1, 2, 5, 9])
def test_cholesky_factor_and_solve_match_numpy(m):
    rng = np.random.default_rng(m)
    B = rng.normal(size=(m, m + 2))
    G = B @ B.T + 1e-3 * np.eye(m)
    r = rng.normal(size=m)
    work = G.copy()
    assert dense.cholesky_in_place(work, m, 0.0)
    L = np.tril(work)
    np.testing.assert_allclose(L, np.linalg.cholesky(G), rtol=1e-12, atol=1e-14)
    y = np.empty(m)
    dense.cholesky_solve(work, r, y, m)
    np.testing.assert_allclose(y, np.linalg.solve(G, r), rtol=1e-10)


def test_cholesky_refuses_what_is_not_positive_definite_or_not_above_the_floor():
    indefinite = np.array([[1.0, 2.0], [2.0, 1.0]])
    assert not dense.cholesky_in_place(indefinite.copy(), 2, 0.0)
    assert not dense.cholesky_in_place(np.array([[np.nan]]), 1, 0.0)
    assert not dense.cholesky_in_place(np.array([[1e-3]]), 1, 1e-2)
    assert dense.cholesky_in_place(np.array([[1e-3]]), 1, 1e-4)


def test_callers_carry_the_fingerprint_of_the_dense_kernels():
    expected = dense.fingerprint(dense)
    for module in (cgi, fxp, wls, nlp_newton):
        module.freshness.ensure()
        assert module._SOURCES == expected
        assert module._built_with() == expected
        assert module.freshness.done and module.freshness.ensure() is False  # once


def test_refresh_recompiles_a_file_whose_cache_predates_its_callees(tmp_path, monkeypatch):
    # A file like cgi.py: a cached kernel and the fingerprint it was built with.
    (tmp_path / "stale_probe.py").write_text(
        "from numba import njit\n"
        "SOURCES = 1\n\n"
        "@njit(cache=True)\n"
        "def _built_with():\n    return SOURCES\n\n"
        "@njit(cache=True)\n"
        "def kernel(x):\n    return x + SOURCES\n")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(tmp_path))
    probe = importlib.import_module("stale_probe")
    try:
        assert probe.kernel(1) == 2 and probe._built_with() == 1
        assert dense.refresh(probe._built_with, 1, probe) is False
        probe.SOURCES = 2  # the callee's sources changed: the fingerprint with them
        assert probe.kernel(1) == 2  # numba kept the compiled code
        assert dense.refresh(probe._built_with, 2, probe) is True
        assert probe._built_with() == 2 and probe.kernel(1) == 3
        assert dense.refresh(probe._built_with, 2, probe) is False
    finally:
        sys.modules.pop("stale_probe", None)
