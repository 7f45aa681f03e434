import sys

from quadscout.services.estimator.main import main

sys.exit(main())
