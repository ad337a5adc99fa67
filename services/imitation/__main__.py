import sys

from services.common.service import main_for
from services.imitation.config import ImitationConfig
from services.imitation.service import ImitationService

if __name__ == "__main__":
    sys.exit(main_for(ImitationService, ImitationConfig))
