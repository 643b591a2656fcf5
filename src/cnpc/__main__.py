"""``python -m cnpc``: the same as the ``cnpc`` command."""

import sys

from cnpc.cli import main

sys.exit(main())
