import sys

from quadscout.services.metrics.main import main

sys.exit(main())
