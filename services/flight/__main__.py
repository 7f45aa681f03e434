import sys

from quadscout.services.flight.main import main

sys.exit(main())
