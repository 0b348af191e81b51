"""``python -m benchmarks`` is ``slice-bench``."""

import sys

from benchmarks.cli import main

sys.exit(main())
