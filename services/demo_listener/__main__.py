import sys

from services.demo_listener.main import main

sys.exit(main())
