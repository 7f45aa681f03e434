"""The MAVLink side of the bridge: vehicle state, telemetry → quadscout messages, commands → MAVLink.

No Zenoh here. `MavlinkProtocol` is fed every received MAVLink message (`handle`) and the stack's commands
(`on_cmd_vel`, `on_cmd_arm`); `poll(wall)` sends what is due (our heartbeat, the setpoint stream, command
retries, stream-rate requests). It sends through a pymavlink `MAVLink` encoder (`conn.mav`), so a test can
drive it with any transport. Times: `wall` is time.monotonic() seconds; stamps on what it returns are the
vehicle's time (seconds since the autopilot booted, rebased so the first message seen is t = 0).

Setpoints: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_OFFSET_NED with only vx, vy, vz and yaw_rate
used (type_mask ignores position, acceleration and yaw). BODY_OFFSET_NED velocities are in the vehicle's
heading frame (yaw only, z down) on PX4 and ArduPilot — exactly our cmd/vel "body" frame with y and z
flipped — and the autopilot rotates them with its own current heading, so no heading of ours (which drifts
from the autopilot's) enters the command. A cmd/vel in the "world" frame is turned into the heading frame
with the yaw of our latest state/pose (the estimator's world yaw), as the sim does with its own yaw.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.geometry import GRAVITY
from quadscout.services.bridge_mavlink import frames
from quadscout.services.bridge_mavlink.params import BridgeMavlinkParams

log = logging.getLogger("quadscout.bridge_mavlink")

# pymavlink's enum values, spelled out so this module imports without a dialect (they are MAVLink common).
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_SENSOR_ROTATION_PITCH_270 = 25  # pointing down

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK): a set bit = ignore the field
TM_X, TM_Y, TM_Z, TM_VX, TM_VY, TM_VZ, TM_AX, TM_AY, TM_AZ = (1 << i for i in range(9))
TM_FORCE, TM_YAW, TM_YAW_RATE = 512, 1024, 2048
VELOCITY_YAW_RATE_MASK = TM_X | TM_Y | TM_Z | TM_AX | TM_AY | TM_AZ | TM_YAW  # = 0b0000_0101_1100_0111 = 1479

PX4_MAIN_MODE_OFFBOARD = 6  # PX4 custom_mode = main_mode << 16 | sub_mode << 24
ARDUCOPTER_MODE_GUIDED = 4

MSG_IDS = {"HIGHRES_IMU": 105, "SCALED_IMU": 26, "ATTITUDE": 30, "DISTANCE_SENSOR": 132,
           "LOCAL_POSITION_NED": 32}

AUTOPILOT_NAMES = {MAV_AUTOPILOT_PX4: "PX4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot",
                   MAV_AUTOPILOT_GENERIC: "generic"}


class VehicleClock:
    """Vehicle boot time (s) → stack stamps: rebased to 0 at the first message; a reboot continues the count."""

    def __init__(self) -> None:
        self.offset: float | None = None
        self.last_boot = -math.inf
        self.last_stamp = 0.0
        self.last_wall = 0.0
        self.reboots = 0

    def stamp(self, boot_s: float, wall: float) -> float:
        if self.offset is None:
            self.offset = boot_s
        elif boot_s < self.last_boot - 1.0:  # time went back by more than a jitter: the autopilot rebooted
            self.reboots += 1
            self.offset = boot_s - self.last_stamp
            self.last_boot = -math.inf
        t = boot_s - self.offset
        if boot_s >= self.last_boot:
            self.last_boot, self.last_stamp, self.last_wall = boot_s, t, wall
        return max(t, 0.0)

    def now(self, wall: float) -> float | None:
        """The vehicle's time now, extrapolated from its newest stamp by wall time (None before any)."""
        if self.offset is None:
            return None
        return self.last_stamp + max(0.0, wall - self.last_wall)


@dataclass
class PendingCommand:
    name: str
    command: int
    params: tuple[float, ...]
    sent: int = 0
    last_sent: float = -math.inf


class MavlinkProtocol:
    """Vehicle state, telemetry decoding and the command stream. See the module docstring."""

    def __init__(self, mav: Any, params: BridgeMavlinkParams) -> None:
        self.mav = mav  # a pymavlink MAVLink encoder: *_send(...) methods
        self.p = params
        self.clock = VehicleClock()
        x, y, z, yaw = params.local_to_world
        self.local = frames.LocalToWorld(x, y, z, yaw)
        self.target_system = 0
        self.target_component = 0
        self.autopilot: int | None = None
        self.vehicle_type: int | None = None
        self.armed = False
        self.custom_mode = 0
        self.last_vehicle_heartbeat = -math.inf
        self.lost_reported = False
        self.attitude: tuple[float, float, float] | None = None  # NED/FRD, rad
        self.have_highres = False
        self.cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # FLU heading frame, CCW yaw rate
        self.last_cmd_wall = -math.inf
        self.world_yaw: float | None = None  # from state/pose, for world-frame commands
        self.hovering = True
        self.cmd_new = False
        self.want_armed: bool | None = None
        self.pending: list[PendingCommand] = []
        self.takeoff_sent = False
        self.next_heartbeat = -math.inf
        self.next_setpoint = -math.inf
        self.streams_requested = False
        self.counters: dict[str, int] = {}

    # --- helpers ------------------------------------------------------------------------------------
    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    @property
    def autopilot_name(self) -> str:
        return AUTOPILOT_NAMES.get(self.autopilot, f"autopilot {self.autopilot}") if self.autopilot is not None \
            else "none"

    def connected(self, wall: float) -> bool:
        """A vehicle heartbeat within heartbeat_timeout."""
        return wall - self.last_vehicle_heartbeat <= self.p.heartbeat_timeout

    def describe(self) -> str:
        return (f"{self.autopilot_name} vehicle (MAV_TYPE {self.vehicle_type}) system {self.target_system} "
                f"component {self.target_component}")

    # --- inbound MAVLink ----------------------------------------------------------------------------
    def handle(self, msg: Any, wall: float) -> list[tuple[str, Any]]:
        """One received MAVLink message → the (topic, quadscout message) pairs to publish."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.count("mavlink_bad_data")
            return []
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, wall)
            return []
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return []  # another system on the link (a GCS, a second vehicle)
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return []
        self.count("rx_" + kind.lower())
        return handler(msg, wall) or []

    def _on_heartbeat(self, msg: Any, wall: float) -> None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            return  # not a flight controller
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.target_system and src != self.target_system:
            return
        first = self.autopilot is None
        self.target_system, self.target_component = src, comp
        self.autopilot, self.vehicle_type = int(msg.autopilot), int(msg.type)
        was_armed = self.armed
        self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)
        self.last_vehicle_heartbeat = wall
        self.count("vehicle_heartbeats")
        if first:
            log.info("connected to a %s", self.describe())
        elif self.lost_reported:
            log.info("vehicle heartbeat is back (%s)", self.describe())
        self.lost_reported = False
        if self.armed != was_armed:
            log.info("vehicle %s", "armed" if self.armed else "disarmed")

    def _attitude_enu(self) -> tuple[float, float, float]:
        if self.attitude is None:
            return 0.0, 0.0, 0.0
        roll, pitch, _ = frames.attitude_ned_to_enu(*self.attitude)
        return roll, pitch, self.local.heading(self.attitude[2])  # yaw in our world frame

    def _on_attitude(self, msg: Any, wall: float) -> None:
        self.clock.stamp(msg.time_boot_ms * 1e-3, wall)
        self.attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))  # rides on the next IMU sample

    def _imu(self, stamp: float, acc_frd: tuple[float, float, float],
             gyro_frd: tuple[float, float, float]) -> list[tuple[str, Any]]:
        if self.attitude is None:
            self.count("imu_without_attitude")  # the AHRS attitude is part of our Imu: wait for ATTITUDE
            return []
        roll, pitch, yaw = self._attitude_enu()
        imu = M.Imu(M.Header(stamp, 0, "body"), frames.frd_to_flu(acc_frd), frames.frd_to_flu(gyro_frd),
                    roll, pitch, yaw)
        return [(K.SENSOR_IMU, imu)]

    def _imu_stamp(self, time_usec: int, wall: float) -> float:
        # PX4 stamps HIGHRES_IMU with boot time; a Unix-epoch time (some autopilots) is not comparable with the
        # time_boot_ms of the other messages: use the vehicle clock extrapolated instead.
        if time_usec < 1e12:
            return self.clock.stamp(time_usec * 1e-6, wall)
        now = self.clock.now(wall)
        return 0.0 if now is None else now

    def _on_highres_imu(self, msg: Any, wall: float) -> list[tuple[str, Any]]:
        self.have_highres = True
        stamp = self._imu_stamp(msg.time_usec, wall)
        return self._imu(stamp, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro))

    def _on_scaled_imu(self, msg: Any, wall: float) -> list[tuple[str, Any]]:
        if self.have_highres:
            return []  # HIGHRES_IMU is the better source when both come
        stamp = self.clock.stamp(msg.time_boot_ms * 1e-3, wall)
        g = GRAVITY * 1e-3  # mG → m/s²
        return self._imu(stamp, (msg.xacc * g, msg.yacc * g, msg.zacc * g),
                         (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3))  # mrad/s → rad/s

    def _on_distance_sensor(self, msg: Any, wall: float) -> list[tuple[str, Any]]:
        if msg.orientation != MAV_SENSOR_ROTATION_PITCH_270:
            self.count("distance_not_downward")
            return []
        stamp = self.clock.stamp(msg.time_boot_ms * 1e-3, wall)
        fov = float(getattr(msg, "horizontal_fov", 0.0) or 0.0) or self.p.sonar_fov
        rng = M.Range(M.Header(stamp, 0, "sonar"), msg.current_distance * 0.01, msg.min_distance * 0.01,
                      msg.max_distance * 0.01, fov)  # cm → m
        return [(K.SENSOR_SONAR, rng)]

    def _on_local_position_ned(self, msg: Any, wall: float) -> list[tuple[str, Any]]:
        stamp = self.clock.stamp(msg.time_boot_ms * 1e-3, wall)
        roll, pitch, yaw = self._attitude_enu()
        pose = M.PoseEstimate(M.Header(stamp, 0, "world"), self.local.position((msg.x, msg.y, msg.z)),
                              self.local.velocity((msg.vx, msg.vy, msg.vz)), roll, pitch, yaw,
                              np.zeros((0, 0)), [])
        return [(K.STATE_VEHICLE_POSE, pose)]

    def _on_command_ack(self, msg: Any, wall: float) -> None:
        for pc in list(self.pending):
            if pc.command == msg.command:
                if msg.result == MAV_RESULT_IN_PROGRESS:
                    pc.last_sent = wall  # wait on
                    continue
                self.pending.remove(pc)
                if msg.result == MAV_RESULT_ACCEPTED:
                    log.info("%s accepted by the vehicle", pc.name)
                    self.count("commands_accepted")
                    if pc.command == MAV_CMD_COMPONENT_ARM_DISARM and pc.params[0] == 1.0:
                        self._after_arm()
                else:
                    log.error("%s rejected by the vehicle (MAV_RESULT %d)", pc.name, msg.result)
                    self.count("commands_rejected")
                    if pc.command == MAV_CMD_DO_SET_MODE:  # never arm in a mode our setpoints do not drive
                        self.pending = [q for q in self.pending if q.command != MAV_CMD_COMPONENT_ARM_DISARM]
                        log.error("not arming: the vehicle would not fly our setpoints")

    def _after_arm(self) -> None:
        if self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA and self.p.takeoff_altitude > 0 and not self.takeoff_sent:
            self.takeoff_sent = True  # GUIDED ignores velocity targets on the ground: take off first
            self.pending.append(PendingCommand("take-off", MAV_CMD_NAV_TAKEOFF,
                                               (0, 0, 0, math.nan, math.nan, math.nan, self.p.takeoff_altitude)))

    # --- inbound from the stack ---------------------------------------------------------------------
    def on_cmd_vel(self, msg: M.VelocityCommand, wall: float) -> bool:
        """Take a cmd/vel; False (and counted) when a world-frame command arrives before any state/pose."""
        vx, vy = msg.vx, msg.vy
        if msg.header.frame == "world":
            if self.world_yaw is None:
                self.count("cmd_world_without_pose")
                return False
            vx, vy = frames.world_velocity_to_heading_frame(msg.vx, msg.vy, self.world_yaw)
        self.cmd = (float(vx), float(vy), float(msg.vz), float(msg.yaw_rate))
        self.last_cmd_wall = wall
        self.cmd_new = True  # sent at the next poll, not at the next tick of the stream: no added latency
        return True

    def on_pose(self, msg: M.PoseEstimate) -> None:
        self.world_yaw = float(msg.yaw)

    def on_cmd_arm(self, arm: bool, wall: float) -> bool:
        """Arm (and switch to OFFBOARD / GUIDED) or disarm. Refused (False) while the vehicle is not heard."""
        if not self.connected(wall):
            since = wall - self.last_vehicle_heartbeat
            why = "never heard" if not math.isfinite(since) else f"silent for {since:.1f} s"
            log.error("refusing to %s: no heartbeat from the vehicle (%s, timeout %.1f s)",
                      "arm" if arm else "disarm", why, self.p.heartbeat_timeout)
            self.count("arm_refused")
            return False
        self.want_armed = arm
        self.pending = [pc for pc in self.pending if pc.command not in (MAV_CMD_DO_SET_MODE,
                                                                       MAV_CMD_COMPONENT_ARM_DISARM)]
        if arm:
            self.takeoff_sent = False
            # The setpoint stream is already running (PX4 accepts OFFBOARD only with setpoints coming in).
            self.pending.append(self._mode_command())
            self.pending.append(PendingCommand("arm", MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0)))
        else:
            self.pending.append(PendingCommand("disarm", MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0, 0, 0, 0, 0, 0)))
        return True

    def _mode_command(self) -> PendingCommand:
        if self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return PendingCommand("mode GUIDED", MAV_CMD_DO_SET_MODE,
                                  (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODE_GUIDED, 0, 0, 0, 0, 0))
        return PendingCommand("mode OFFBOARD", MAV_CMD_DO_SET_MODE,
                              (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0, 0, 0, 0, 0))

    # --- outbound -----------------------------------------------------------------------------------
    def setpoint(self, wall: float) -> tuple[float, float, float, float]:
        """The FRD heading-frame (vx, vy, vz, yaw_rate) to send now: the last cmd/vel, or a hover when stale."""
        stale = wall - self.last_cmd_wall > self.p.cmd_timeout
        if stale != self.hovering:
            self.hovering = stale
            if stale and math.isfinite(self.last_cmd_wall):
                log.warning("no cmd/vel for %.2f s: commanding a hover", self.p.cmd_timeout)
                self.count("hover_engaged")
        if stale:
            return 0.0, 0.0, 0.0, 0.0
        return frames.body_velocity_to_frd(*self.cmd)

    def poll(self, wall: float, boot_ms: int) -> None:
        """Send whatever is due at `wall`; `boot_ms` is our own time since start (ms) for time_boot_ms fields."""
        if wall >= self.next_heartbeat:
            self.next_heartbeat = wall + 1.0
            self.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        if self.autopilot is not None and not self.connected(wall) and not self.lost_reported:
            self.lost_reported = True
            log.error("vehicle heartbeat lost (%.1f s without one): arming refused until it is back",
                      wall - self.last_vehicle_heartbeat)
            self.count("vehicle_lost")
        if self.target_system and not self.streams_requested:
            self.streams_requested = True
            self.request_streams()
        if self.target_system and (wall >= self.next_setpoint or self.cmd_new):
            # the stream restarts its period at every new command; a late loop never bursts to catch up
            period = 1.0 / self.p.setpoint_rate
            if self.cmd_new or not math.isfinite(self.next_setpoint):
                self.next_setpoint = wall + period
            else:
                nxt = self.next_setpoint + period
                self.next_setpoint = nxt if nxt > wall else wall + period
            self.cmd_new = False
            vx, vy, vz, yr = self.setpoint(wall)
            self.mav.set_position_target_local_ned_send(
                boot_ms & 0xFFFFFFFF, self.target_system, self.target_component, MAV_FRAME_BODY_OFFSET_NED,
                VELOCITY_YAW_RATE_MASK, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, yr)
            self.count("setpoints_sent")
        # One command at a time, in order: the mode switch is answered before the arm goes out.
        while self.pending and wall - self.pending[0].last_sent >= self.p.command_timeout:
            pc = self.pending[0]
            if pc.sent >= self.p.command_retries:
                self.pending.pop(0)
                log.error("%s: no answer from the vehicle after %d tries", pc.name, pc.sent)
                self.count("commands_unanswered")
                continue
            self.mav.command_long_send(self.target_system, self.target_component, pc.command, pc.sent,
                                       *pc.params)
            pc.sent += 1
            pc.last_sent = wall
            if pc.sent == 1:
                log.info("sent %s", pc.name)
            break

    def request_streams(self) -> None:
        """Ask for the telemetry we use at our rates (MAV_CMD_SET_MESSAGE_INTERVAL, µs between messages)."""
        rates = {"HIGHRES_IMU": self.p.imu_rate, "SCALED_IMU": self.p.imu_rate, "ATTITUDE": self.p.imu_rate,
                 "DISTANCE_SENSOR": self.p.sonar_rate, "LOCAL_POSITION_NED": self.p.pose_rate}
        for name, hz in rates.items():
            self.mav.command_long_send(self.target_system, self.target_component, MAV_CMD_SET_MESSAGE_INTERVAL,
                                       0, MSG_IDS[name], 1e6 / hz, 0, 0, 0, 0, 0)
