"""`python -m services.sim [--gui] [--endpoint E] [--ns NS] [--set key=value ...]`."""

import sys

from services.common.service import main_for
from services.sim.config import SimConfig
from services.sim.service import SimService

if __name__ == "__main__":
    sys.exit(main_for(SimService, SimConfig, extra_args=SimService.add_args))
