"""The MAVLink bridge as a real process against an emulated vehicle (tests/bridge/mav_emulator.py).

A Zenoh router runs in the test; the bridge is `python -m quadscout.services.bridge_mavlink --config
configs/real_mavlink.toml --set ...` talking to the emulator over UDP on 127.0.0.1. The test publishes cmd/arm
and cmd/vel on the bus and checks what the vehicle receives, and checks the telemetry decoded on our keys.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config

from ..conftest import REPO, endpoint_overrides, free_port
from ..conftest import wait_until as conftest_wait_until
from . import mav_emulator as emu

pytestmark = pytest.mark.timeout(300)

CONFIG = REPO / "configs" / "real_mavlink.toml"
# The bound of a wait for something that takes milliseconds on a quiet machine: generous, because this machine
# is shared and a starved process can lag by seconds. A wait returns as soon as its condition holds.
LOADED = 60.0


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(pred, timeout: float, what: str):
    """conftest's wait_until, asking every 20 ms (the emulated vehicle's messages come at 50 Hz)."""
    return conftest_wait_until(pred, timeout, what, period=0.02)


class Bus:
    """A client session of the test's router: publishes commands, keeps decoded messages per topic."""

    def __init__(self, port: int) -> None:
        cfg = load_config(CONFIG, endpoint_overrides(port), check_services=False)
        self.keys = K.Keys(cfg.stack.vehicle)
        self.session = zenoh.open(zenoh_config(cfg.zenoh, mode="client"))
        self.got: dict[str, list] = defaultdict(list)
        self.lock = threading.Lock()
        self.seq = 0

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            topic = self.keys.topic_of(key)
            try:
                msgs = M.each_sample(M.decode(key, sample.payload.to_bytes(), str(sample.encoding)))
            except M.DecodeError as e:
                msgs = [e]
            with self.lock:
                self.got[topic] += [(time.monotonic(), m) for m in msgs]  # sensor/imu: one sample per batch

        self.sub = self.session.declare_subscriber(self.keys.all_data(), on_sample)

    def messages(self, topic: str) -> list:
        with self.lock:
            return [m for _, m in self.got[topic]]

    def publish(self, topic: str, msg) -> None:
        msg = M.as_sent(topic, msg)  # a pose goes on state/pose as a batch of one
        self.seq += 1
        msg.header.seq = self.seq
        payload, enc = M.encode(msg)
        self.session.put(self.keys.data(topic), payload, encoding=zenoh.Encoding(enc))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def start_bridge(port: int, udp: int, log_path: Path, *extra: str) -> subprocess.Popen:
    sets = [*endpoint_overrides(port), 'stack.services=["bridge_mavlink"]', 'stack.required=["bridge_mavlink"]',
            f'bridge_mavlink.url="udpin:127.0.0.1:{udp}"', *extra]
    cmd = [sys.executable, "-m", "quadscout.services.bridge_mavlink", "--config", str(CONFIG)]
    for s in sets:
        cmd += ["--set", s]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=log_path.open("w"))


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.returncode


class Rig:
    def __init__(self, tmp: Path, autopilot: str, *extra: str) -> None:
        self.port, self.udp = free_port(), free_udp_port()
        ep = f"tcp/127.0.0.1:{self.port}"
        cfg = load_config(CONFIG, endpoint_overrides(self.port), check_services=False)
        self.router = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=[ep]))
        self.bus = Bus(self.port)
        # PX4 leaves OFFBOARD after 0.5 s without a setpoint; the emulator allows 2 s, so that a bridge starved
        # for a moment by a loaded machine is not taken for one that stopped its stream
        self.vehicle = emu.VehicleEmulator(self.udp, autopilot, offboard_loss=2.0)
        self.vehicle.start()
        self.log_path = tmp / f"bridge_{autopilot}.log"
        # the defaults (3 s of heartbeat silence, 1 s for an ACK), not shorter ones: the emulator runs in this
        # test's process, which a loaded machine can starve for a second, and a late heartbeat or ACK would be
        # taken for a lost vehicle or a lost command (arming refused, the arm given up after its retries)
        self.proc = start_bridge(self.port, self.udp, self.log_path, "bridge_mavlink.heartbeat_timeout=3.0",
                                 "bridge_mavlink.command_timeout=1.0", *extra)

    def log(self) -> str:
        return self.log_path.read_text()

    def wait_connected(self) -> None:
        wait_until(lambda: "connected to a" in self.log() or self.proc.poll() is not None, LOADED, "the bridge")
        assert self.proc.poll() is None, self.log()

    def close(self) -> None:
        stop(self.proc)
        self.vehicle.stop()
        self.bus.close()
        self.router.close()


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("px4"), "px4")
    try:
        rig.wait_connected()
        yield rig
    finally:
        rig.close()


def test_connects_detects_px4_and_heartbeats_both_ways(px4):
    assert "connected to a PX4 vehicle (MAV_TYPE 2)" in px4.log()
    hb = wait_until(lambda: px4.vehicle.snapshot().gcs_heartbeats, LOADED, "the bridge's heartbeat")
    assert all(t == emu.mav.MAV_TYPE_ONBOARD_CONTROLLER and ap == emu.mav.MAV_AUTOPILOT_INVALID
               for _, t, ap in hb)
    # 1 Hz: wait for a few (not a fixed sleep: a starved bridge sends late), then check they are not a flood
    walls = wait_until(lambda: (w := [w for w, _, _ in px4.vehicle.snapshot().gcs_heartbeats]) and len(w) >= 4
                       and w, LOADED, "four heartbeats")
    # the rate from the mean spacing; one spacing alone carries the receiver's scheduling jitter (a fresh-clone
    # CI run on a loaded machine saw 0.68 s between two heartbeats sent 1 s apart). Never faster than 1 Hz;
    # slower only as much as a loaded machine delays a process (the bridge schedules each 1 s after the last)
    assert 0.8 < (walls[-1] - walls[0]) / (len(walls) - 1) < 5.0
    assert min(b - a for a, b in zip(walls, walls[1:], strict=False)) > 0.3  # no bursts


def test_requests_telemetry_streams(px4):
    cmds = wait_until(lambda: len(px4.vehicle.commands_of(emu.mav.MAV_CMD_SET_MESSAGE_INTERVAL)) >= 5, LOADED,
                      "stream requests") and px4.vehicle.commands_of(emu.mav.MAV_CMD_SET_MESSAGE_INTERVAL)
    intervals = {int(c.params[0]): c.params[1] for c in cmds}
    assert intervals[105] == pytest.approx(1e4)  # HIGHRES_IMU at 100 Hz
    assert intervals[30] == pytest.approx(1e4)  # ATTITUDE
    assert intervals[132] == pytest.approx(5e4)  # DISTANCE_SENSOR at 20 Hz
    assert intervals[32] == pytest.approx(1e6 / 30)  # LOCAL_POSITION_NED


def test_telemetry_arrives_decoded_on_our_keys(px4):
    wait_until(lambda: len(px4.bus.messages(K.SENSOR_IMU)) > 20 and px4.bus.messages(K.SENSOR_SONAR)
               and px4.bus.messages(K.STATE_VEHICLE_POSE) and len(px4.bus.messages(K.SIM_CLOCK)) > 5,
               LOADED, "telemetry")
    for topic in (K.SENSOR_IMU, K.SENSOR_SONAR, K.STATE_VEHICLE_POSE, K.SIM_CLOCK):
        bad = [m for m in px4.bus.messages(topic) if isinstance(m, Exception)]
        assert not bad, bad[:1]
    imu = px4.bus.messages(K.SENSOR_IMU)[-1]
    ax, ay, az = emu.ACC
    assert imu.specific_force.tolist() == pytest.approx([ax, -ay, -az], abs=1e-5)  # FRD → FLU
    gx, gy, gz = emu.GYRO
    assert imu.angular_rate.tolist() == pytest.approx([gx, -gy, -gz], abs=1e-6)
    r, p, y = emu.ATT
    assert (imu.roll, imu.pitch, imu.yaw) == pytest.approx((r, -p, math.pi / 2 - y), abs=1e-6)
    assert imu.header.frame == "body"
    sonar = px4.bus.messages(K.SENSOR_SONAR)
    assert {round(s.range, 4) for s in sonar} == {emu.DOWN_CM / 100}  # the forward sensor is not our sonar
    assert (sonar[-1].min_range, sonar[-1].max_range) == pytest.approx((0.02, 4.0))
    pose = px4.bus.messages(K.STATE_VEHICLE_POSE)[-1]
    n, e, d = emu.LOCAL_POS
    assert pose.position.tolist() == pytest.approx([e, n, -d])
    vn, ve, vd = emu.LOCAL_VEL
    assert pose.velocity.tolist() == pytest.approx([ve, vn, -vd], abs=1e-6)
    assert pose.yaw == pytest.approx(math.pi / 2 - y, abs=1e-6)
    # stamps: the vehicle's boot time (starts at 1000 s in the emulator) rebased to the first message
    clock = [m.header.stamp for m in px4.bus.messages(K.SIM_CLOCK)]
    assert all(b > a for a, b in zip(clock, clock[1:], strict=False))
    assert 0.0 < clock[-1] < 60.0
    assert abs(imu.header.stamp - clock[-1]) < 1.0
    # IMU stamps are the vehicle's time, not the time of arrival: each received stamp is the boot time of an
    # IMU message the vehicle sent, less one constant offset (the first message's time), however late the
    # messages came (loss allowed for). The emulator keeps the boot time of every IMU message it sent.
    stamps = np.array([m.header.stamp for m in px4.bus.messages(K.SENSOR_IMU)[-20:]])
    sent = np.array(px4.vehicle.snapshot().imu_sent)

    def all_sent(offset: float) -> bool:
        return bool(all(np.abs(sent - (t + offset)).min() < 2e-6 for t in stamps))

    assert any(all_sent(s - stamps[-1]) for s in sent[-500:]), "IMU stamps that the vehicle did not send"
    gaps = np.diff(stamps)
    assert (gaps > 0).all() and np.median(gaps) < 0.05  # in order; most at the 10 ms of its 100 Hz


def test_setpoints_frame_mask_and_rate_then_velocity_and_hover(px4):
    veh = px4.vehicle
    wait_until(lambda: len(veh.snapshot().setpoints) > 20, LOADED, "setpoints")
    now = time.monotonic()
    # configured 20 Hz, and never more (the stream does not burst to catch up); PX4 needs > 2 Hz, and even a
    # bridge starved by a loaded machine keeps well above that. The exact rate is test_command_latency's
    # business (-m realtime) and the protocol test's (test_setpoint_stream_rate_and_no_burst).
    assert 5.0 <= veh.setpoint_rate(now) <= 24.0
    # nothing commanded yet: a hover (all zero)
    sp = veh.snapshot().setpoints[-1]
    assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
    # a body-frame command at 10 Hz for 1 s
    for _ in range(10):
        px4.bus.publish(K.CMD_VEL, M.VelocityCommand(M.Header(0.0, 0, "body"), 1.0, 0.5, 0.2, 0.3))
        last_cmd = time.monotonic()
        time.sleep(0.1)
    sp = wait_until(lambda: next((s for s in reversed(veh.snapshot().setpoints) if s.vx != 0.0), None), LOADED,
                    "the commanded setpoint")
    assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == pytest.approx((1.0, -0.5, -0.2, -0.3))  # FLU → FRD
    # stop commanding: after cmd_timeout (0.5 s) + a setpoint period the bridge commands a hover; never before
    wait_until(lambda: veh.snapshot().setpoints[-1].vx == 0.0, LOADED, "the hover")
    first_zero = next(s for s in veh.snapshot().setpoints if s.wall > last_cmd and s.vx == 0.0)
    print(f"hover {first_zero.wall - last_cmd:.3f} s after the last cmd/vel; "
          f"setpoint rate {veh.setpoint_rate(now):.1f} Hz")
    assert first_zero.wall - last_cmd >= 0.5
    # 0.55–0.6 s on a quiet machine; the bound is for a loaded one (-m realtime holds it to 0.8 s)
    assert first_zero.wall - last_cmd <= 3.0
    zero = veh.snapshot().setpoints[-1]
    assert (zero.vy, zero.vz, zero.yaw_rate) == (0.0, 0.0, 0.0)
    assert veh.snapshot().errors == []
    assert "commanding a hover" in px4.log()


@pytest.mark.realtime
def test_command_latency(px4):
    """A new cmd/vel goes out at once, not at the next tick of the 20 Hz stream (a wall-clock bound: run it on a
    machine with a free core, `python -m pytest -m realtime`; the protocol test checks the logic in any case)."""
    veh = px4.vehicle
    lat = []
    for i in range(15):
        v = 0.1 * (i + 1)
        t0 = time.monotonic()
        px4.bus.publish(K.CMD_VEL, M.VelocityCommand(M.Header(0.0, 0, "body"), v, 0.0, 0.0, 0.0))
        sp = wait_until(lambda v=v, t0=t0: next((s for s in reversed(veh.snapshot().setpoints)
                                          if s.wall >= t0 and s.vx == pytest.approx(v)), None), LOADED, "the setpoint",
                        period=0.001)
        lat.append(sp.wall - t0)
        time.sleep(0.07)
    lat.sort()
    print(f"cmd/vel → SET_POSITION_TARGET latency: median {lat[7] * 1e3:.1f} ms, max {lat[-1] * 1e3:.1f} ms")
    assert lat[7] < 0.025  # half the stream period: it did not wait for the tick


def test_world_frame_command_uses_the_estimated_yaw(px4):
    veh = px4.vehicle
    pose = M.PoseEstimate(M.Header(0.0, 0, "world"), yaw=math.pi / 2, covariance=M.np.zeros((0, 0)))
    px4.bus.publish(K.STATE_POSE, pose)
    time.sleep(0.2)
    for _ in range(5):  # north at 1 m/s while facing north = forward
        px4.bus.publish(K.CMD_VEL, M.VelocityCommand(M.Header(0.0, 0, "world"), 0.0, 1.0, 0.0, 0.0))
        time.sleep(0.1)
    # the first setpoint after the commands that carries one (a starved bridge may still be on the hover)
    sent = time.monotonic()
    sp = wait_until(lambda: next((s for s in veh.snapshot().setpoints if s.wall >= sent - 0.6 and s.vx != 0.0),
                                 None), LOADED, "a world-frame setpoint")
    assert (sp.vx, sp.vy) == pytest.approx((1.0, 0.0), abs=1e-6)


def test_arm_switches_to_offboard_then_arms(px4):
    veh = px4.vehicle
    px4.bus.publish(K.CMD_ARM, M.ArmCommand(M.Header(), True))
    wait_until(lambda: veh.armed, LOADED, "the vehicle armed")
    assert veh.offboard
    mode = veh.commands_of(emu.mav.MAV_CMD_DO_SET_MODE)
    arm = veh.commands_of(emu.mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert mode[-1].result == emu.mav.MAV_RESULT_ACCEPTED and int(mode[-1].params[1]) == 6  # OFFBOARD
    assert arm[-1].params[0] == 1.0 and mode[-1].wall < arm[-1].wall  # mode first, then arm
    # keeps OFFBOARD: the setpoint stream never gaps beyond PX4's loss timeout
    time.sleep(1.0)
    assert veh.offboard and veh.snapshot().offboard_lost == []
    # and the bridge saw the vehicle arm (its heartbeat counter, on status/bridge_mavlink)
    wait_until(lambda: any(isinstance(h, M.Heartbeat) and h.counters.get("vehicle_armed") == 1
                           for h in px4.bus.messages("status/bridge_mavlink")), LOADED, "vehicle_armed in the heartbeat")
    px4.bus.publish(K.CMD_ARM, M.ArmCommand(M.Header(), False))
    wait_until(lambda: not veh.armed, LOADED, "the vehicle disarmed")


def test_refuses_to_arm_without_a_vehicle_heartbeat(px4):
    veh = px4.vehicle
    n_arm = len(veh.commands_of(emu.mav.MAV_CMD_COMPONENT_ARM_DISARM))
    veh.mute = True
    try:
        wait_until(lambda: "vehicle heartbeat lost" in px4.log(), LOADED, "the bridge to notice the silence")
        px4.bus.publish(K.CMD_ARM, M.ArmCommand(M.Header(), True))
        wait_until(lambda: "refusing to arm" in px4.log(), LOADED, "the refusal")
        time.sleep(1.0)
        assert len(veh.commands_of(emu.mav.MAV_CMD_COMPONENT_ARM_DISARM)) == n_arm
        assert not veh.armed
    finally:
        veh.mute = False
    wait_until(lambda: "vehicle heartbeat is back" in px4.log(), LOADED, "the heartbeat back")
    px4.bus.publish(K.CMD_ARM, M.ArmCommand(M.Header(), True))
    wait_until(lambda: veh.armed, LOADED, "arming once the heartbeat is back")


def test_ardupilot_guided_scaled_imu_and_takeoff(tmp_path):
    rig = Rig(tmp_path, "ardupilot")
    try:
        rig.wait_connected()
        assert "connected to a ArduPilot vehicle" in rig.log()
        wait_until(lambda: len(rig.bus.messages(K.SENSOR_IMU)) > 5, LOADED, "IMU from SCALED_IMU")
        imu = rig.bus.messages(K.SENSOR_IMU)[-1]
        ax, ay, az = emu.ACC
        assert imu.specific_force.tolist() == pytest.approx([ax, -ay, -az], abs=0.01)  # mG quantisation
        gx, gy, gz = emu.GYRO
        assert imu.angular_rate.tolist() == pytest.approx([gx, -gy, -gz], abs=1e-3)
        wait_until(lambda: len(rig.vehicle.snapshot().setpoints) > 5, LOADED, "setpoints")
        rig.bus.publish(K.CMD_ARM, M.ArmCommand(M.Header(), True))
        wait_until(lambda: rig.vehicle.airborne, LOADED, "GUIDED, armed, take-off")
        assert rig.vehicle.custom_mode == emu.COPTER_GUIDED
        takeoff = rig.vehicle.commands_of(emu.mav.MAV_CMD_NAV_TAKEOFF)[-1]
        assert takeoff.params[6] == pytest.approx(0.5)
        assert rig.vehicle.snapshot().errors == []
    finally:
        rig.close()


def test_no_vehicle_is_a_clear_error(tmp_path):
    port = free_port()
    cfg = load_config(CONFIG, endpoint_overrides(port), check_services=False)
    router = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=cfg.zenoh.router_listen))
    log_path = tmp_path / "bridge.log"
    proc = start_bridge(port, free_udp_port(), log_path, "bridge_mavlink.connect_timeout=1.0")
    try:
        # bounded: from the moment it starts waiting (after its start-up, which a loaded machine stretches),
        # 1 s of waiting and an exit
        wait_until(lambda: "waiting up to 1.0 s" in log_path.read_text() or proc.poll() is not None, LOADED,
                   "the bridge to start waiting")
        t0 = time.monotonic()
        code = proc.wait(timeout=LOADED)
        assert time.monotonic() - t0 < 20.0
    finally:
        stop(proc)
        router.close()
    text = log_path.read_text()
    assert code == 2
    assert "no MAVLink heartbeat from a vehicle on udpin:127.0.0.1:" in text and "within 1.0 s" in text
