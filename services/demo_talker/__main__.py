import sys

from quadscout.services.demo_talker.main import main

sys.exit(main())
