"""Makes metrics_synthetic.py (hand-made worlds, next to this file) importable; the `truth` fixture."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from metrics_synthetic import room_truth  # noqa: E402


@pytest.fixture
def truth():
    return room_truth()
