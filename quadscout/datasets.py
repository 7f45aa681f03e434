"""The real data shipped in the repository (data/README.md gives provenance, citation and checksums)."""

from __future__ import annotations

from pathlib import Path

from quadscout.common.config import REPO_ROOT

DATA_DIR = REPO_ROOT / "data"


def intel_lab() -> Path:
    """The Intel Research Lab folder (intel-lab-first5505.clf, intel.relations); FileNotFoundError if absent."""
    folder = DATA_DIR / "intel-lab"
    missing = [n for n in ("intel-lab-first5505.clf", "intel.relations") if not (folder / n).is_file()]
    if missing:
        raise FileNotFoundError(f"{folder}: missing {', '.join(missing)} (shipped with the repository; "
                                "see data/README.md)")
    return folder
