"""``python -m services.force_control [--endpoint E] [--ns NS] [--data-dir D] [--set k=v]``."""

import sys

from services.force_control.service import main

if __name__ == "__main__":
    sys.exit(main())
