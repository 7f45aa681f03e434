"""Parameters of the MAVLink bridge (docs/bridge.md)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class BridgeMavlinkParams:
    url: str = field(default="udpin:127.0.0.1:14540", metadata={
        "doc": "pymavlink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device"})
    baud: int = field(default=57600, metadata={"doc": "serial baud rate (serial URLs only)", "min": 1200})
    source_system: int = field(default=1, metadata={"doc": "our MAVLink system id (same as the vehicle's, as "
                                                           "an onboard computer)", "min": 1, "max": 255})
    source_component: int = field(default=191, metadata={"doc": "our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)",
                                                         "min": 1, "max": 255})
    connect_timeout: float = field(default=10.0, metadata={
        "doc": "wall s to wait for the vehicle's first heartbeat before giving up", "unit": "s", "min": 0.1})
    heartbeat_timeout: float = field(default=3.0, metadata={
        "doc": "vehicle heartbeat silence after which it is reported lost (and arming refused)", "unit": "s",
        "min": 0.1})
    setpoint_rate: float = field(default=20.0, metadata={
        "doc": "SET_POSITION_TARGET_LOCAL_NED rate (PX4 leaves offboard below 2 Hz)", "unit": "Hz",
        "min": 10.0, "max": 200.0})
    cmd_timeout: float = field(default=0.5, metadata={
        "doc": "no cmd/vel for this long → command a hover (zero velocity)", "unit": "s", "min": 0.05})
    clock_rate: float = field(default=50.0, metadata={"doc": "sim/clock rate from the vehicle's time", "unit": "Hz",
                                                      "min": 1.0, "max": 1000.0})
    imu_rate: float = field(default=100.0, metadata={"doc": "IMU and ATTITUDE rate requested", "unit": "Hz",
                                                     "min": 1.0, "max": 1000.0})
    sonar_rate: float = field(default=20.0, metadata={"doc": "DISTANCE_SENSOR rate requested", "unit": "Hz",
                                                      "min": 1.0, "max": 1000.0})
    pose_rate: float = field(default=30.0, metadata={"doc": "LOCAL_POSITION_NED rate requested", "unit": "Hz",
                                                     "min": 1.0, "max": 1000.0})
    command_retries: int = field(default=3, metadata={"doc": "sends of a mode/arm command without an ACK",
                                                      "min": 1, "max": 20})
    command_timeout: float = field(default=1.0, metadata={"doc": "wait for a COMMAND_ACK before resending",
                                                          "unit": "s", "min": 0.05})
    takeoff_altitude: float = field(default=0.5, metadata={
        "doc": "ArduPilot only: MAV_CMD_NAV_TAKEOFF altitude after arming (GUIDED ignores velocities on the "
               "ground); 0 = none", "unit": "m", "min": 0.0, "max": 10.0})
    sonar_fov: float = field(default=0.5, metadata={"doc": "sonar cone when DISTANCE_SENSOR gives none",
                                                    "unit": "rad", "min": 0.0, "max": 3.2})
    local_to_world: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0], metadata={
        "doc": "the autopilot's local frame in our world: x, y, z (m), yaw of its east axis from world +x (rad)"})

    def validate(self) -> None:
        if len(self.local_to_world) != 4:
            raise ValueError(f"local_to_world: expected [x, y, z, yaw], got {self.local_to_world!r}")
