"""A cProfile of a service's loop on request, for docs/benchmarks.md.

    QUADSCOUT_PROFILE=/path/prefix quadscout up      # each service writes /path/prefix_<service>.prof
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

ENV = "QUADSCOUT_PROFILE"


@contextmanager
def profiled(service: str, env: Mapping[str, str] = os.environ) -> Iterator[None]:
    """Profile the block when `env` sets QUADSCOUT_PROFILE; its stats go to <prefix>_<service>.prof when the
    block ends normally (a loop that raises leaves no half profile)."""
    prefix = env.get(ENV)
    if not prefix:
        yield
        return
    import cProfile

    prof = cProfile.Profile()
    prof.enable()
    yield
    prof.disable()
    prof.dump_stats(f"{prefix}_{service}.prof")
