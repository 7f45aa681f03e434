"""Snapshots a restarted service resumes from (issue 18): one pickled dict per service in the stack's state
folder, tagged with the run it belongs to.

A service writes its state as it goes (`save_snapshot`) and, at start-up, takes it back only when it is a
restart of the same run (`load_snapshot`): a first start deletes what a reused folder holds, and a snapshot
of another run (map, start, seed, vehicle, version in `meta`) is refused.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from quadscout.common.mapio import atomic_write


def save_snapshot(path: Path, state: dict[str, Any]) -> bytes:
    """Pickle `state` into `path` (a temporary file renamed into place: a kill mid-write leaves the last
    snapshot whole; no fsync, since a killed process loses nothing the kernel holds). Returns the bytes
    written. Raises what pickling or writing raises."""
    blob = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    atomic_write(path, lambda fh: fh.write(blob), fsync=False)
    return blob


def load_snapshot(path: Path, is_restart: bool, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The state saved at `path` when this start is a restart of the run `meta` names; None when there is
    none or this is a first start (then a snapshot left there, from a folder used again, is deleted).
    Raises ValueError for another run's snapshot, and what unpickling raises for a damaged one."""
    if not path.exists():
        return None
    if not is_restart:
        path.unlink(missing_ok=True)
        return None
    state = pickle.loads(path.read_bytes())
    if not isinstance(state, dict) or state.get("meta") != meta:
        raise ValueError(f"another run's ({state.get('meta') if isinstance(state, dict) else type(state).__name__})")
    return state
