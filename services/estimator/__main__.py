import sys

from services.estimator.main import main

sys.exit(main())
