"""docker-compose.yml and the default stack config name the same services and commands."""

from __future__ import annotations

import yaml

from quadscout.common.config import load_config

from ..conftest import REPO


def test_compose_matches_the_default_stack() -> None:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    cfg = load_config(REPO / "configs" / "default.toml", check_services=False)
    services = compose["services"]
    assert [s for s in services if s not in ("credentials", "tools")] == ["router", *cfg.stack.services]
    assert services["router"]["command"][:2] == ["quadscout", "router"]
    for name in cfg.stack.services:
        cmd = services[name]["command"]
        assert cmd[:3] == ["python", "-m", f"quadscout.services.{name}"], cmd
        assert cmd[cmd.index("--config") + 1] == "configs/default.toml"
        assert "zenoh.connect=['tls/router:7447']" in cmd
        assert f"zenoh.credentials='/creds/{name}.json'" in cmd  # each service as itself
        assert "router" in services[name]["depends_on"]
        assert (REPO / "services" / name).is_dir()
    assert "Dockerfile" in {p.name for p in REPO.iterdir()}


def test_compose_keeps_the_router_on_its_network_with_tls_and_access_control() -> None:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    services = compose["services"]
    assert not any("ports" in s for s in services.values())  # nothing published on the host's 0.0.0.0
    router = services["router"]["command"]
    assert router[router.index("--listen") + 1] == "tls/router:7447"  # the compose network's name, TLS
    assert "zenoh.credentials_dir='/creds'" in router and "zenoh.tls_certificate='/creds/router.pem'" in router
    for name, svc in services.items():
        joined = " ".join(svc["command"])
        assert "tcp/" not in joined and "0.0.0.0" not in joined, name
    assert "quadscout credentials /creds --tls router" in " ".join(services["credentials"]["command"])
