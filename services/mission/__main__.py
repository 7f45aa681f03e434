import sys

from services.mission.main import main

sys.exit(main())
