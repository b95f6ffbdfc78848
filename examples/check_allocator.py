"""The conformance suite on an allocator: the package's `qp`, and one of your own.

`check_allocator` checks the interface, bad input, finite outputs and truthful statuses
on generated problems of every family, warm starts, reuse, shape changes and
repeatability; it raises an AssertionError naming every broken promise. Your own
allocator subclasses `allocation.Allocator` with a `name`, its `tags` and `_solve`;
the base class validates the input and checks the status it claims.

Run:  python examples/check_allocator.py
"""

# [readme:conformance]
import numpy as np

from allocation import Allocator, AllocatorTags, Outcome, Status, make_allocator
from allocation.testing.conformance import check_allocator

check_allocator(lambda: make_allocator("qp"), count=26, repeat_rtol=1e-9)  # qp: to round-off


class LeastNorm(Allocator):
    """Your own: the least-norm solution of A tau = b, bounds ignored (numpy's lstsq)."""

    name = "least_norm"
    tags = AllocatorTags(respects_bounds=False)    # it does not see them: say so

    def _solve(self, problem, warm_start):
        tau = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
        return Outcome(tau, Status.SUBOPTIMAL, {"solver": "numpy lstsq"})


report = check_allocator(LeastNorm, count=26)     # raises AssertionError on a broken promise
print(report.statuses.statuses)                   # e.g. Counter({'bounds_violated': 22, ...})
# [/readme:conformance]
