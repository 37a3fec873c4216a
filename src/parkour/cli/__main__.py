"""``python -m parkour.cli ...``: the ``parkour`` command without its console script."""

import sys

from parkour.cli import main

sys.exit(main())
