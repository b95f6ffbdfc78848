"""Test support for allocator authors and this package's tests.

* :mod:`allocation.testing.families`: seeded generators of valid problems with known
  reachability;
* :mod:`allocation.testing.optimality`: an independent proof of optimality;
* :mod:`allocation.testing.conformance`: :func:`~allocation.testing.conformance.check_allocator`
  and its checks, and campaigns that count broken promises;
* :mod:`allocation.testing.strategies`: hypothesis strategies over the families
  (needs hypothesis).

Nothing is imported here, so that ``allocation`` never pays for it.
"""
