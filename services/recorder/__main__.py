import sys

from services.common.service import main_for
from services.recorder.config import RecorderConfig
from services.recorder.service import RecorderService

if __name__ == "__main__":
    sys.exit(main_for(RecorderService, RecorderConfig))
