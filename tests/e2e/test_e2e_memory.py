"""Memory over a long mission (issue 18): no service's resident memory grows by more than 10 % between the middle
and the end of a map2 mission. Metrics once grew by ~0.06 MB per sim second (a list of Python floats per truth
sample; now float64 arrays). The RSS of every service is sampled from outside every 5 s of sim time (its pid from
its heartbeat). A whole map2 mission, ~10 min of wall time here: behind the `kill` marker."""

from __future__ import annotations

import pytest

from .faults import SERVICES, FaultRun, rss_mb

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.kill]

EVERY = 5.0  # s of sim time between samples


@pytest.mark.timeout(3600)
def test_no_service_grows_more_than_ten_percent_from_the_middle_to_the_end_of_map2(tmp_path) -> None:
    run = FaultRun(tmp_path, map_name="map2", timeout=3000.0)
    run.samples = []

    def sample(r: FaultRun) -> None:
        if r.latest.get("mission/status") is not None and r.latest["mission/status"].phase in ("Landing", "Landed"):
            return  # the mission is over: what follows is the shutdown
        r.samples.append((r.stamp, {s: rss_mb(p) for s, p in r.pids.items()}))

    for k in range(1, 400):
        run.at(k * EVERY, f"rss {k}", sample)
    run.run()
    assert run.report is not None and run.samples, run.explain()
    t_end, last = run.samples[-1]
    t_mid, mid = min(run.samples, key=lambda s: abs(s[0] - t_end / 2))
    rows = [f"{s:<11} {mid.get(s, float('nan')):7.1f} MB at t={t_mid:5.0f} s  {last.get(s, float('nan')):7.1f} MB at "
            f"t={t_end:5.0f} s  {100 * (last[s] / mid[s] - 1):+5.1f} %" for s in SERVICES if s in mid and s in last]
    print("\n".join(rows))
    assert len(rows) == len(SERVICES), rows
    grown = {s: last[s] / mid[s] - 1 for s in SERVICES}
    assert max(grown.values()) <= 0.10, "\n".join(rows)
