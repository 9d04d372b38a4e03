"""``python -m lfkernels.golden``: the ``lfkernels golden`` command (:func:`lfkernels.golden._cli.main`)."""

import sys

from ._cli import main

sys.exit(main())
