"""``python -m benchmarks``: the same as the ``rmpc-bench`` console script."""

import sys

from benchmarks.cli import main

sys.exit(main())
