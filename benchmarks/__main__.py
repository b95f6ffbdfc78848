"""``python -m benchmarks``: the same as the ``uvms-bench`` console script."""

import sys

from .cli import main

# The guard matters: worker processes (forkserver) re-import the main module.
if __name__ == "__main__":
    sys.exit(main())
