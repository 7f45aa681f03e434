import sys

from services.flight.main import main

sys.exit(main())
