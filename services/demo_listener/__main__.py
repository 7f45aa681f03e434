import sys

from quadscout.services.demo_listener.main import main

sys.exit(main())
