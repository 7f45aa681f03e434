"""configs/real_mavlink.toml: loads, swaps sim + sensors + metrics for the bridge, real time."""

from __future__ import annotations

from quadscout.common.config import REPO_ROOT, load_config


def test_real_mavlink_config_loads_and_swaps_the_vehicle():
    cfg = load_config(REPO_ROOT / "configs" / "real_mavlink.toml", check_services=False)
    st = cfg.stack
    assert st.services[0] == "bridge_mavlink"
    assert not {"sim", "sensors", "metrics"} & set(st.services)
    assert st.lockstep is False and st.rtf_value() == 1.0
    # every other service of the simulated stack is still there, in the same order
    default = load_config(REPO_ROOT / "configs" / "default.toml", check_services=False).stack.services
    assert [s for s in default if s not in ("sim", "sensors", "metrics")] == st.services[1:]
    for s in st.services:
        assert (REPO_ROOT / "services" / s).is_dir(), s
    for topic in ("sensor/imu", "sensor/sonar", "sim/clock", "state/vehicle_pose"):
        assert st.producers[topic] == "bridge_mavlink"
    p = cfg.service("bridge_mavlink")
    assert p.url.startswith("udpin:") and p.setpoint_rate >= 10.0 and p.cmd_timeout == 0.5


def test_real_mavlink_config_loads_with_overrides_like_the_supervisor_passes():
    cfg = load_config(REPO_ROOT / "configs" / "real_mavlink.toml",
                      ['bridge_mavlink.url="tcp:127.0.0.1:5760"', "bridge_mavlink.setpoint_rate=30"],
                      check_services=False)
    assert cfg.service("bridge_mavlink").url == "tcp:127.0.0.1:5760"
    assert cfg.service("bridge_mavlink").setpoint_rate == 30.0
