import sys

from quadscout.services.navigation.main import main

sys.exit(main())
