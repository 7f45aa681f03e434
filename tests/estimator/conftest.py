"""Makes the synthetic-flight generator (estimator_synthetic.py, next to this file) importable."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
