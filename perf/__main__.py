"""``python -m perf``: the benchmark harness (:mod:`lfkernels.bench`)."""

import sys

from lfkernels.bench import main

sys.exit(main())
