"""`quadscout experiment --backend ray` on a Ray started inside the test (ray.init(num_cpus=2), nothing
external): the same run folders and the same tables as the local backend's for the same seeds."""

from __future__ import annotations

from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[cluster]" or ".[test]")')

from quadscout import experiment  # noqa: E402
from quadscout.results import read_csv  # noqa: E402

from .sweep_helpers import SMOKE, SMOKE_RUNS, flight_of, load_json, reproducible  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

# files every run folder has whose bytes the same seed must repeat (the logs carry times and pids)
SAME_BYTES = ("trajectory.csv", "map.pgm", "map.yaml", "trajectory.png", "heatmap.png", "coverage.png")
DETERMINISTIC = ("map", "algorithm", "start", "seed", "status", "reason", "attempts", "d", "t", "coverage",
                 "collisions")


@pytest.fixture
def local_ray(monkeypatch):
    monkeypatch.setenv("RAY_worker_niceness", "0")  # Ray's default 15 would fly slower beside other work
    for attempt in range(2):
        try:
            ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
            break
        except Exception as e:
            # Ray gives its raylet a fixed 30 s to register: on an overloaded machine a second start succeeds
            ray.shutdown()
            if attempt or "timed out during startup" not in str(e):
                raise
    try:
        yield ray
    finally:
        ray.shutdown()


def files_of(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


@pytest.mark.timeout(900)
def test_ray_flies_the_same_missions_as_the_local_pool(tmp_path: Path, smoke_local, local_ray, capsys) -> None:
    out = tmp_path / "ray"
    rc = experiment.main(["--sweep", str(SMOKE), "--out", str(out), "--backend", "ray", "--work-dir",
                          str(tmp_path / "work")])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "on ray, 1 node with 2 CPUs, 2 CPUs per mission" in printed
    local = smoke_local.out
    for name in SMOKE_RUNS:
        a, b = local / "runs" / name, out / "runs" / name
        reproducible(a)
        reproducible(b)
        assert files_of(a) == files_of(b), name
        for f in SAME_BYTES:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f"{name}/{f} differs between the backends"
        ra, rb = load_json(a / "report.json"), load_json(b / "report.json")
        assert flight_of(ra) == flight_of(rb), name
        assert (ra["d"], ra["t"], ra["coverage"]["final"]) == (rb["d"], rb["t"], rb["coverage"]["final"])
        assert load_json(b / "mission.json")["mission"] == load_json(a / "mission.json")["mission"]
    rows_local, rows_ray = read_csv(local / "results.csv"), read_csv(out / "results.csv")
    assert [{k: r[k] for k in DETERMINISTIC} for r in rows_local] == [
        {k: r[k] for k in DETERMINISTIC} for r in rows_ray]
    assert all(r["host"] and r["cpu"] and r["commit"] for r in rows_ray)

    def tables(md: str) -> str:
        return md[md.index("\n## "):]

    assert tables((out / "results.md").read_text()) == tables((local / "results.md").read_text())
    assert "| backend | ray, 1 node with 2 CPUs, 2 CPUs per mission |" in (out / "results.md").read_text()
