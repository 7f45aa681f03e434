"""docker-compose.yml and the default stack config name the same services and commands."""

from __future__ import annotations

import yaml

from quadscout.common.config import load_config

from ..conftest import REPO


def test_compose_matches_the_default_stack() -> None:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    cfg = load_config(REPO / "configs" / "default.toml", check_services=False)
    services = compose["services"]
    assert list(services) == ["router", *cfg.stack.services]
    assert services["router"]["command"][:2] == ["quadscout", "router"]
    for name in cfg.stack.services:
        cmd = services[name]["command"]
        assert cmd[:3] == ["python", "-m", f"quadscout.services.{name}"], cmd
        assert cmd[cmd.index("--config") + 1] == "configs/default.toml"
        assert "zenoh.connect=['tcp/router:7447']" in cmd
        assert "router" in services[name]["depends_on"]
        assert (REPO / "services" / name).is_dir()
    assert "Dockerfile" in {p.name for p in REPO.iterdir()}
