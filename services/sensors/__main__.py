import sys

from quadscout.services.sensors.main import main

sys.exit(main())
