"""``python -m lfkernels.cli``: the ``lfkernels`` command line (:func:`lfkernels.cli.main`)."""

import sys

from . import main

sys.exit(main())
