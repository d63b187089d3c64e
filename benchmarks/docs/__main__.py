"""``python -m benchmarks.docs``: the same as ``rmpc-bench docs``."""

import sys

from benchmarks.docs import main

sys.exit(main())
