import sys

from services.mapper.main import main

sys.exit(main())
