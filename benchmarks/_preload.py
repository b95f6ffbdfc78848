"""Imported by the forkserver of the sweeps' process pool (:data:`benchmarks.sweep._PRELOAD`)
before it forks any worker: loads what every valve and snapshots task needs, the model's
compiled kernels (:func:`models.kernels.load`) and the paper's baseline allocator
(``fixed``: the allocation package's compiled kernels), so that every forked worker
inherits them instead of loading them itself (about 0.3 s of CPU each).

Best effort: a failure here only leaves the workers cold (the forkserver must not die
of it; the task that needs what failed reports the error itself).
"""

import contextlib

with contextlib.suppress(Exception):
    from models import kernels

    kernels.load()
    from benchmarks.options import make_named_allocator

    make_named_allocator("fixed")
