"""The MAVLink bridge service: a PX4 or ArduPilot vehicle in place of sim + sensors (docs/bridge.md).

Reads cmd/vel, cmd/arm and state/pose; writes sensor/imu, sensor/sonar, state/vehicle_pose and sim/clock
(the vehicle's time, so the stack's timers run). Runs with stack.lockstep = false: the vehicle lives in
real time. The service drives its own loop: MAVLink in, the stack's commands in, setpoints and heartbeats
out, every few milliseconds (select() on the link, so it sleeps while nothing comes).
"""

from __future__ import annotations

import logging
import math
import os
import select
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 (DISTANCE_SENSOR's fov etc.)

from pymavlink import mavutil  # noqa: E402

from quadscout.common import keys as K  # noqa: E402
from quadscout.common import messages as M  # noqa: E402
from quadscout.common.node import Node, run_service  # noqa: E402
from quadscout.services.bridge_mavlink.protocol import MavlinkProtocol  # noqa: E402

log = logging.getLogger("quadscout.bridge_mavlink")

HINT = ("is the autopilot on and the URL right? (PX4 SITL: udpin:0.0.0.0:14540, ArduPilot SITL: "
        "tcp:127.0.0.1:5760, a telemetry radio: /dev/ttyUSB0 with bridge_mavlink.baud)")


class Bridge:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.p = node.cfg.service("bridge_mavlink")
        try:
            self.conn = mavutil.mavlink_connection(self.p.url, baud=self.p.baud, source_system=self.p.source_system,
                                                   source_component=self.p.source_component, autoreconnect=True)
        except Exception as e:  # pymavlink raises socket, serial and value errors
            raise ConnectionError(f"cannot open the MAVLink link {self.p.url!r}: {e}") from None
        self.proto = MavlinkProtocol(self.conn.mav, self.p)
        self.t0 = time.monotonic()
        self.last_clock = -math.inf
        self.next_clock = 0.0

    def boot_ms(self, wall: float) -> int:
        return int((wall - self.t0) * 1000)

    def wait_for_vehicle(self) -> None:
        """Bounded wait for the first heartbeat of a flight controller; ConnectionError naming the URL if none."""
        deadline = time.monotonic() + self.p.connect_timeout
        log.info("waiting up to %.1f s for a vehicle heartbeat on %s", self.p.connect_timeout, self.p.url)
        while self.proto.autopilot is None:
            wall = time.monotonic()
            if wall > deadline:
                raise ConnectionError(f"no MAVLink heartbeat from a vehicle on {self.p.url} within "
                                      f"{self.p.connect_timeout:.1f} s: {HINT}")
            self.proto.poll(wall, self.boot_ms(wall))  # our heartbeat: a udpout/tcp peer learns of us
            self.receive(wall, publish=False)
            self.sleep(0.05)

    def receive(self, wall: float, publish: bool = True) -> int:
        n = 0
        while n < 500:  # bounded, so a flood cannot starve the command stream
            try:
                m = self.conn.recv_match(blocking=False)
            except (OSError, ValueError) as e:
                self.node.counters["link_errors"] += 1
                log.debug("MAVLink receive failed: %s", e)
                break
            if m is None:
                break
            n += 1
            for topic, msg in self.proto.handle(m, wall):
                if publish:
                    self.node.now = msg.header.stamp
                    self.node.publish(topic, msg)
        return n

    def publish_clock(self, wall: float) -> None:
        if wall < self.next_clock:
            return
        self.next_clock = wall + 1.0 / self.p.clock_rate
        t = self.proto.clock.now(wall)
        if t is None or t <= self.last_clock:
            return
        self.last_clock = t
        self.node.now = t
        self.node.publish(K.SIM_CLOCK, M.Clock(self.node.header(), 1.0))

    def sleep(self, timeout: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None or timeout <= 0:
            time.sleep(max(timeout, 0.0))
            return
        try:
            select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    # --- the stack's inputs -------------------------------------------------------------------------
    def on_cmd_vel(self, msg: M.VelocityCommand) -> None:
        if self.proto.on_cmd_vel(msg, time.monotonic()):
            self.node.counters["cmd_vel"] += 1

    def on_cmd_arm(self, msg: M.ArmCommand) -> None:
        self.proto.on_cmd_arm(msg.arm, time.monotonic())

    def on_pose(self, msg: M.PoseEstimate) -> None:
        self.proto.on_pose(msg)

    def run(self) -> None:
        next_stats = 0.0
        while not self.node.stopped:
            wall = time.monotonic()
            self.receive(wall)
            self.node.pump()
            self.node.process_until(math.inf)
            wall = time.monotonic()
            self.proto.poll(wall, self.boot_ms(wall))
            self.publish_clock(wall)
            if wall >= next_stats:
                next_stats = wall + 0.5
                c = self.node.counters
                c.update(self.proto.counters)
                c["vehicle_connected"] = int(self.proto.connected(wall))
                c["vehicle_armed"] = int(self.proto.armed)
                c["autopilot"] = self.proto.autopilot_name
                c["hovering"] = int(self.proto.hovering)
                c["vehicle_reboots"] = self.proto.clock.reboots
            due = min(self.proto.next_setpoint, self.next_clock) - time.monotonic()
            self.sleep(min(max(due, 0.0), 0.005))

    def on_shutdown(self) -> None:
        # The setpoint stream stops with us; PX4 then leaves OFFBOARD after COM_OF_LOSS_T (its failsafe) and
        # ArduPilot GUIDED stops after its own velocity timeout. Send one last hover so it holds meanwhile.
        wall = time.monotonic()
        self.proto.last_cmd_wall = -math.inf
        self.proto.next_setpoint = -math.inf
        if self.proto.target_system:
            self.proto.poll(wall, self.boot_ms(wall))
        self.conn.close()


def setup(node: Node) -> Bridge:
    if node.lockstep:
        log.warning("bridge_mavlink runs a real vehicle in real time: set stack.lockstep = false")
    b = Bridge(node)
    b.wait_for_vehicle()
    node.subscribe(K.CMD_VEL, b.on_cmd_vel)
    node.subscribe(K.CMD_ARM, b.on_cmd_arm)
    node.subscribe(K.STATE_POSE, b.on_pose, queue="latest")
    return b


def main(argv: list[str] | None = None) -> int:
    return run_service("bridge_mavlink", setup, argv, loop=lambda node, bridge: bridge.run())
