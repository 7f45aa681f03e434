import sys

from quadscout.services.mapper.main import main

sys.exit(main())
