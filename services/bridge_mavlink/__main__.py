"""python -m services.bridge_mavlink --config FILE [--set k=v ...]"""
import sys

from services.bridge_mavlink.main import main

sys.exit(main())
