import sys

from services.demo_talker.main import main

sys.exit(main())
