"""A MAVLink vehicle emulated with pymavlink over UDP loopback, for the bridge tests.

It behaves like the parts of PX4 / ArduPilot the bridge relies on, and checks what it is sent:
- heartbeats at 1 Hz (autopilot PX4 or ArduPilot, MAV_TYPE_QUADROTOR), armed flag and custom mode in them;
  `mute` stops them (a lost link);
- COMMAND_LONG: DO_SET_MODE (PX4: OFFBOARD accepted only while setpoints stream at ≥ 2 Hz, as PX4 does;
  ArduPilot: GUIDED), COMPONENT_ARM_DISARM, NAV_TAKEOFF (ArduPilot, only armed in GUIDED),
  SET_MESSAGE_INTERVAL — each answered with COMMAND_ACK;
- SET_POSITION_TARGET_LOCAL_NED: target ids, frame and type_mask are checked (a wrong one is an error in
  `errors`), every setpoint is kept with its arrival time; in OFFBOARD a gap > `offboard_loss` s leaves
  OFFBOARD (PX4's failsafe) and is recorded;
- telemetry with known values: HIGHRES_IMU (PX4) or SCALED_IMU (ArduPilot), ATTITUDE, DISTANCE_SENSOR
  (downward, and a forward one the bridge must ignore), LOCAL_POSITION_NED, all stamped with a boot time
  that starts at `boot_offset` s.
Only 127.0.0.1.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink

PX4_OFFBOARD = 6 << 16  # custom_mode of PX4 OFFBOARD (main mode 6)
PX4_POSCTL = 3 << 16
COPTER_GUIDED = 4
COPTER_STABILIZE = 0
VELOCITY_YAW_RATE_MASK = 0b0000_0101_1100_0111  # ignore x y z, ax ay az, yaw: use vx vy vz and yaw_rate

# Telemetry values (autopilot frames: NED / FRD) and rates
ATT = (0.1, 0.2, 0.3)  # roll, pitch, yaw (rad)
ACC = (0.5, -0.25, -9.7)  # m/s², FRD (specific force: at rest z reads −g)
GYRO = (0.01, 0.02, -0.03)  # rad/s, FRD
DOWN_CM = 123
LOCAL_POS = (1.0, 2.0, -3.0)  # NED, m
LOCAL_VEL = (0.4, -0.2, 0.1)  # NED, m/s


@dataclass
class Setpoint:
    wall: float
    frame: int
    type_mask: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float


@dataclass
class Command:
    wall: float
    command: int
    params: tuple
    result: int


@dataclass
class Log:
    setpoints: list[Setpoint] = field(default_factory=list)
    commands: list[Command] = field(default_factory=list)
    gcs_heartbeats: list[tuple[float, int, int]] = field(default_factory=list)  # (wall, type, autopilot)
    errors: list[str] = field(default_factory=list)
    offboard_lost: list[float] = field(default_factory=list)
    imu_sent: list[float] = field(default_factory=list)  # boot time (s) of every IMU message sent


class VehicleEmulator(threading.Thread):
    def __init__(self, port: int, autopilot: str = "px4", *, boot_offset: float = 1000.0, imu_hz: float = 100.0,
                 offboard_loss: float = 0.5) -> None:
        super().__init__(daemon=True, name="mav-emulator")
        self.autopilot = autopilot
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.boot_offset = boot_offset
        self.imu_hz = imu_hz
        self.offboard_loss = offboard_loss
        self.lock = threading.Lock()
        self.log = Log()
        self.mute = False
        self.armed = False
        self.custom_mode = PX4_POSCTL if autopilot == "px4" else COPTER_STABILIZE
        self.airborne = False
        self.stop_event = threading.Event()
        self.t0 = time.monotonic()

    # --- time -----------------------------------------------------------------------------------------
    def boot_s(self) -> float:
        return self.boot_offset + time.monotonic() - self.t0

    def boot_ms(self) -> int:
        return int(self.boot_s() * 1000)

    @property
    def offboard(self) -> bool:
        return self.custom_mode == (PX4_OFFBOARD if self.autopilot == "px4" else COPTER_GUIDED)

    # --- thread -----------------------------------------------------------------------------------------
    def run(self) -> None:
        next_hb = next_imu = next_sonar = next_pos = time.monotonic()
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb += 1.0
                if not self.mute:
                    self.send_heartbeat()
            if now >= next_imu:
                next_imu += 1.0 / self.imu_hz
                self.send_imu()
            if now >= next_sonar:
                next_sonar += 0.05
                self.send_distance()
            if now >= next_pos:
                next_pos += 1.0 / 30.0
                self.send_local_position()
            self.receive()
            self.check_offboard(now)
            time.sleep(0.001)
        self.conn.close()

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=5.0)

    # --- outbound -----------------------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        ap = mav.MAV_AUTOPILOT_PX4 if self.autopilot == "px4" else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode, mav.MAV_STATE_ACTIVE)

    def send_imu(self) -> None:
        self.conn.mav.attitude_send(self.boot_ms(), *ATT, 0.0, 0.0, 0.0)
        if self.autopilot == "px4":
            usec = int(self.boot_s() * 1e6)
            with self.lock:
                self.log.imu_sent.append(usec * 1e-6)
            self.conn.mav.highres_imu_send(usec, *ACC, *GYRO, 0, 0, 0, 0, 0, 0, 0, 0x3F)
        else:  # ArduPilot's SCALED_IMU: mG and mrad/s
            g = 9.80665
            self.conn.mav.scaled_imu_send(self.boot_ms(), *(round(a / g * 1000) for a in ACC),
                                          *(round(w * 1000) for w in GYRO), 0, 0, 0)

    def send_distance(self) -> None:
        self.conn.mav.distance_sensor_send(self.boot_ms(), 2, 400, DOWN_CM, mav.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                                           mav.MAV_SENSOR_ROTATION_PITCH_270, 0)
        # a forward-looking one, which is not our sonar
        self.conn.mav.distance_sensor_send(self.boot_ms(), 2, 400, 77, mav.MAV_DISTANCE_SENSOR_LASER, 1,
                                           mav.MAV_SENSOR_ROTATION_NONE, 0)

    def send_local_position(self) -> None:
        self.conn.mav.local_position_ned_send(self.boot_ms(), *LOCAL_POS, *LOCAL_VEL)

    def ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    # --- inbound ------------------------------------------------------------------------------------
    def receive(self) -> None:
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            kind = m.get_type()
            now = time.monotonic()
            with self.lock:
                if kind == "HEARTBEAT":
                    self.log.gcs_heartbeats.append((now, m.type, m.autopilot))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.on_setpoint(m, now)
                elif kind == "COMMAND_LONG":
                    self.on_command(m, now)

    def on_setpoint(self, m, now: float) -> None:
        if (m.target_system, m.target_component) != (1, 1):
            self.log.errors.append(f"setpoint for system {m.target_system} component {m.target_component}")
        if m.coordinate_frame != mav.MAV_FRAME_BODY_OFFSET_NED:
            self.log.errors.append(f"setpoint frame {m.coordinate_frame}, expected BODY_OFFSET_NED (9)")
        if m.type_mask != VELOCITY_YAW_RATE_MASK:
            self.log.errors.append(f"setpoint type_mask {m.type_mask:#06x}, expected {VELOCITY_YAW_RATE_MASK:#06x}")
        self.log.setpoints.append(Setpoint(now, m.coordinate_frame, m.type_mask, m.vx, m.vy, m.vz, m.yaw_rate))

    def setpoint_rate(self, now: float, window: float = 1.0) -> float:
        n = sum(1 for s in self.log.setpoints if now - window <= s.wall <= now)
        return n / window

    def on_command(self, m, now: float) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        result = mav.MAV_RESULT_ACCEPTED
        if m.command == mav.MAV_CMD_DO_SET_MODE:
            if self.autopilot == "px4":
                mode = int(m.param2) << 16 | int(m.param3) << 24
                if int(m.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 0:
                    result = mav.MAV_RESULT_DENIED
                elif mode == PX4_OFFBOARD and self.setpoint_rate(now) < 2.0:
                    result = mav.MAV_RESULT_DENIED  # PX4: no OFFBOARD without a setpoint stream
            else:
                mode = int(m.param2)
            if result == mav.MAV_RESULT_ACCEPTED:
                self.custom_mode = mode
        elif m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
            if not self.armed:
                self.airborne = False
        elif m.command == mav.MAV_CMD_NAV_TAKEOFF:
            if not (self.armed and self.offboard) or self.autopilot == "px4":
                result = mav.MAV_RESULT_DENIED
            else:
                self.airborne = True
        elif m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            pass
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        self.log.commands.append(Command(now, m.command, params, result))
        self.ack(m.command, result)

    def check_offboard(self, now: float) -> None:
        with self.lock:
            if (self.autopilot == "px4" and self.offboard and self.log.setpoints
                    and now - self.log.setpoints[-1].wall > self.offboard_loss):
                self.custom_mode = PX4_POSCTL  # PX4's offboard-loss failsafe
                self.log.offboard_lost.append(now)

    # --- for the tests ------------------------------------------------------------------------------
    def snapshot(self) -> Log:
        with self.lock:
            return Log(list(self.log.setpoints), list(self.log.commands), list(self.log.gcs_heartbeats),
                       list(self.log.errors), list(self.log.offboard_lost), list(self.log.imu_sent))

    def commands_of(self, command: int) -> list[Command]:
        with self.lock:
            return [c for c in self.log.commands if c.command == command]
