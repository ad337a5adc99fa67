"""``python -m deploy.compose up|down|status|logs``."""

import sys

from deploy.compose.cli import main

sys.exit(main())
