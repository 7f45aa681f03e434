"""python -m quadscout.services.bridge_mavlink --config FILE [--set k=v ...]"""
import sys

from quadscout.services.bridge_mavlink.main import main

sys.exit(main())
