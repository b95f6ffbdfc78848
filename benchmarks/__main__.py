"""``python -m benchmarks``: the same as the ``uvms-bench`` console script."""

import sys

from .cli import main

sys.exit(main())
