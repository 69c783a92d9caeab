"""``python -m graspmatch.cli``: the command line."""

import sys

from graspmatch.cli import main

sys.exit(main())
