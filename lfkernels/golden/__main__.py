"""``python -m lfkernels.golden``: the ``lfkernels golden`` command (:func:`lfkernels.golden.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
