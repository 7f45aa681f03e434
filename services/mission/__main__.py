import sys

from quadscout.services.mission.main import main

sys.exit(main())
