"""``python -m partaware.cli``: the command line, as the ``partaware`` script runs it (the sweep engine's
children are started this way, so they import this very copy of the package)."""

import sys

from . import main

sys.exit(main())
