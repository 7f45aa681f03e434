"""MavlinkProtocol without a network: command sequencing, retries, rejections, filtering, stale commands."""

from __future__ import annotations

import math

import pytest

from quadscout.common import messages as M
from quadscout.services.bridge_mavlink import protocol as P
from quadscout.services.bridge_mavlink.params import BridgeMavlinkParams


class Msg:
    def __init__(self, kind: str, src: int = 1, comp: int = 1, **fields) -> None:
        self.kind, self.src, self.comp = kind, src, comp
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self.kind

    def get_srcSystem(self) -> int:
        return self.src

    def get_srcComponent(self) -> int:
        return self.comp


class FakeMav:
    """Records what the protocol sends (the *_send methods of a pymavlink MAVLink encoder)."""

    def __init__(self) -> None:
        self.sent: list[tuple] = []

    def heartbeat_send(self, *a):
        self.sent.append(("HEARTBEAT", a))

    def set_position_target_local_ned_send(self, *a):
        self.sent.append(("SETPOINT", a))

    def command_long_send(self, *a):
        self.sent.append(("COMMAND_LONG", a))

    def commands(self, command: int) -> list[tuple]:
        return [a for k, a in self.sent if k == "COMMAND_LONG" and a[2] == command]


def heartbeat(autopilot=P.MAV_AUTOPILOT_PX4, mav_type=2, src=1, comp=1, armed=False):
    return Msg("HEARTBEAT", src, comp, autopilot=autopilot, type=mav_type,
               base_mode=P.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, custom_mode=0)


def connected(autopilot=P.MAV_AUTOPILOT_PX4, **kw) -> tuple[P.MavlinkProtocol, FakeMav]:
    mav = FakeMav()
    proto = P.MavlinkProtocol(mav, BridgeMavlinkParams(**kw))
    proto.handle(heartbeat(autopilot), 0.0)
    return proto, mav


def test_ignores_gcs_and_other_systems():
    mav = FakeMav()
    proto = P.MavlinkProtocol(mav, BridgeMavlinkParams())
    proto.handle(heartbeat(P.MAV_AUTOPILOT_INVALID, P.MAV_TYPE_GCS, src=255), 0.0)
    assert proto.autopilot is None
    proto.handle(heartbeat(src=7, comp=1), 0.0)
    assert (proto.target_system, proto.autopilot_name) == (7, "PX4")
    proto.handle(heartbeat(P.MAV_AUTOPILOT_ARDUPILOTMEGA, src=9), 0.0)  # a second vehicle: not ours
    assert proto.autopilot == P.MAV_AUTOPILOT_PX4
    out = proto.handle(Msg("DISTANCE_SENSOR", src=9, time_boot_ms=0, orientation=25, current_distance=100,
                           min_distance=2, max_distance=400), 0.0)
    assert out == []


def test_mode_then_arm_in_order_with_retries():
    proto, mav = connected(command_timeout=0.5, command_retries=2)
    assert proto.on_cmd_arm(True, 0.1)
    proto.poll(0.1, 100)
    assert len(mav.commands(P.MAV_CMD_DO_SET_MODE)) == 1 and mav.commands(P.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert mav.commands(P.MAV_CMD_DO_SET_MODE)[0][5] == P.PX4_MAIN_MODE_OFFBOARD  # param2
    proto.poll(0.3, 300)  # before the timeout: no resend
    assert len(mav.commands(P.MAV_CMD_DO_SET_MODE)) == 1
    proto.poll(0.7, 700)  # resent, confirmation counter 1
    modes = mav.commands(P.MAV_CMD_DO_SET_MODE)
    assert len(modes) == 2 and modes[1][3] == 1
    proto.handle(Msg("COMMAND_ACK", command=P.MAV_CMD_DO_SET_MODE, result=P.MAV_RESULT_ACCEPTED), 0.8)
    proto.poll(0.8, 800)
    arms = mav.commands(P.MAV_CMD_COMPONENT_ARM_DISARM)
    assert len(arms) == 1 and arms[0][4] == 1.0
    # never acknowledged: given up after command_retries sends
    for t in (1.4, 2.0, 2.6):
        proto.poll(t, int(t * 1000))
    assert len(mav.commands(P.MAV_CMD_COMPONENT_ARM_DISARM)) == 2
    assert proto.counters["commands_unanswered"] == 1 and proto.pending == []


def test_rejected_mode_cancels_the_arm():
    proto, mav = connected(P.MAV_AUTOPILOT_ARDUPILOTMEGA)
    proto.on_cmd_arm(True, 0.1)
    proto.poll(0.1, 100)
    assert mav.commands(P.MAV_CMD_DO_SET_MODE)[0][5] == P.ARDUCOPTER_MODE_GUIDED
    proto.handle(Msg("COMMAND_ACK", command=P.MAV_CMD_DO_SET_MODE, result=4), 0.2)  # MAV_RESULT_FAILED
    for t in (0.3, 2.0, 4.0):
        proto.poll(t, int(t * 1000))
    assert mav.commands(P.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert proto.counters["commands_rejected"] == 1


def test_refuses_to_arm_when_never_heard_or_silent():
    mav = FakeMav()
    proto = P.MavlinkProtocol(mav, BridgeMavlinkParams(heartbeat_timeout=1.0))
    assert not proto.on_cmd_arm(True, 0.0)
    proto.handle(heartbeat(), 0.0)
    assert proto.on_cmd_arm(True, 0.9)
    assert not proto.on_cmd_arm(True, 1.5)
    assert proto.counters["arm_refused"] == 2


def test_setpoint_hover_after_cmd_timeout_and_world_frame():
    proto, _ = connected(cmd_timeout=0.5)
    assert proto.setpoint(0.0) == (0.0, 0.0, 0.0, 0.0)  # nothing commanded: hover
    proto.on_cmd_vel(M.VelocityCommand(M.Header(0.0, 0, "body"), 1.0, 0.5, 0.2, 0.3), 1.0)
    assert proto.setpoint(1.4) == (1.0, -0.5, -0.2, -0.3)
    assert proto.setpoint(1.51) == (0.0, 0.0, 0.0, 0.0) and proto.counters["hover_engaged"] == 1
    # a world-frame command needs our yaw first
    world = M.VelocityCommand(M.Header(0.0, 0, "world"), 1.0, 0.0, 0.0, 0.0)
    assert not proto.on_cmd_vel(world, 2.0)
    proto.on_pose(M.PoseEstimate(yaw=math.pi / 2, covariance=M.np.zeros((0, 0))))
    assert proto.on_cmd_vel(world, 2.0)
    vx, vy, _, _ = proto.setpoint(2.1)  # east while facing north: to the right (FRD +y)
    assert (vx, vy) == pytest.approx((0.0, 1.0))


def test_setpoint_stream_rate_and_no_burst():
    proto, mav = connected(setpoint_rate=20.0)
    t = 0.0
    while t < 2.0:
        proto.poll(t, int(t * 1000))
        t += 0.001
    n = sum(1 for k, _ in mav.sent if k == "SETPOINT")
    assert n == pytest.approx(40, abs=1)
    sp = next(a for k, a in mav.sent if k == "SETPOINT")
    assert sp[3] == P.MAV_FRAME_BODY_OFFSET_NED and sp[4] == P.VELOCITY_YAW_RATE_MASK == 0x5C7
    mav.sent.clear()
    proto.poll(3.0, 3000)  # a loop that was late by a second sends once, not 20 times
    proto.poll(3.001, 3001)
    assert sum(1 for k, _ in mav.sent if k == "SETPOINT") == 1


def test_imu_waits_for_attitude_and_scaled_imu_yields_to_highres():
    proto, _ = connected()
    hi = Msg("HIGHRES_IMU", time_usec=5_000_000, xacc=0.0, yacc=0.0, zacc=-9.8, xgyro=0.0, ygyro=0.0, zgyro=0.1)
    assert proto.handle(hi, 0.0) == [] and proto.counters["imu_without_attitude"] == 1
    proto.handle(Msg("ATTITUDE", time_boot_ms=5000, roll=0.0, pitch=0.0, yaw=0.0), 0.0)
    (topic, imu), = proto.handle(hi, 0.0)
    assert topic == "sensor/imu" and imu.specific_force[2] == pytest.approx(9.8)
    assert imu.angular_rate[2] == pytest.approx(-0.1) and imu.yaw == pytest.approx(math.pi / 2)
    scaled = Msg("SCALED_IMU", time_boot_ms=5010, xacc=0, yacc=0, zacc=-1000, xgyro=0, ygyro=0, zgyro=0)
    assert proto.handle(scaled, 0.0) == []  # HIGHRES_IMU seen: SCALED_IMU ignored


def test_a_new_command_goes_out_at_once_not_at_the_next_tick():
    """What test_command_latency measures in wall time (-m realtime), as logic: a new cmd/vel is sent by the
    very next poll, whenever the stream's next tick is due, and restarts the stream's period."""
    proto, mav = connected(setpoint_rate=20.0)
    proto.poll(0.0, 0)  # the stream's first setpoint; the next is due at 0.05
    mav.sent.clear()
    assert proto.on_cmd_vel(M.VelocityCommand(M.Header(0.0, 0, "body"), 0.7, 0.0, 0.0, 0.0), 0.012)
    proto.poll(0.012, 12)
    sent = [a for k, a in mav.sent if k == "SETPOINT"]
    assert len(sent) == 1 and sent[0][8] == pytest.approx(0.7)  # vx, 38 ms before the tick
    proto.poll(0.05, 50)  # the old tick is gone: the next one is 0.05 s after the command
    assert len([k for k, _ in mav.sent if k == "SETPOINT"]) == 1
    proto.poll(0.062, 62)
    assert len([k for k, _ in mav.sent if k == "SETPOINT"]) == 2
