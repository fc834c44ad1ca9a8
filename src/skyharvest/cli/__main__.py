"""``python -m skyharvest.cli``: the same as the ``skyharvest`` command."""

import sys

from . import main

sys.exit(main())
