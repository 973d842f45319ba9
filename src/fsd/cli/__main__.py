"""``python -m fsd.cli ...``: the same entry point as the ``fsd`` command."""

import sys

from fsd.cli import main

sys.exit(main())
