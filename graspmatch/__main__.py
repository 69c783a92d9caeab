"""``python -m graspmatch``: the command line."""

import sys

try:
    from graspmatch.cli import main
except KeyboardInterrupt:  # Ctrl-C while the command line itself loads
    print("graspmatch: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
