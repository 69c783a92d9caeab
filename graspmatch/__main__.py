"""``python -m graspmatch``: the command line."""

import sys

from graspmatch.cli import main

sys.exit(main())
