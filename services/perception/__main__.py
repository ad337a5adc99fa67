import sys

from services.common.service import main_for
from services.perception.config import PerceptionConfig
from services.perception.service import PerceptionService

if __name__ == "__main__":
    sys.exit(main_for(PerceptionService, PerceptionConfig))
