import sys

from quadscout.services.sim.main import main

sys.exit(main())
