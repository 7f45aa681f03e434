import sys

from services.navigation.main import main

sys.exit(main())
