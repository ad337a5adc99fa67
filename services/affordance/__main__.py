import sys

from services.affordance.config import AffordanceConfig
from services.affordance.service import AffordanceService
from services.common.service import main_for

if __name__ == "__main__":
    sys.exit(main_for(AffordanceService, AffordanceConfig))
