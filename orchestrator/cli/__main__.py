"""``python -m orchestrator.cli``: the ``scaffold`` command (the sweep's trials use it)."""

import sys

from orchestrator.cli.app import main

sys.exit(main())
