import sys

from services.sensors.main import main

sys.exit(main())
