"""Key expressions: the one module that builds Zenoh key strings.

Data:       quadscout/<vehicle>/<group>/<topic>        e.g. quadscout/uav1/sensor/scan
Liveliness: @quadscout/<vehicle>/node/<service>       (keys starting with @ are not matched by quadscout/**)
Heartbeat:  quadscout/<vehicle>/status/<service>
Progress:   quadscout/<vehicle>/sync/<service>         (lockstep: the last sim stamp a service has finished)

Topics are the "<group>/<topic>" part; services name them with the constants below.
"""

from __future__ import annotations

import re

ROOT = "quadscout"

# --- topics (group/topic) -------------------------------------------------------------------
CMD_VEL = "cmd/vel"
CMD_ARM = "cmd/arm"
SIM_TRUTH = "sim/truth"
SIM_CLOCK = "sim/clock"
SIM_COLLISION = "sim/collision"
SENSOR_IMU = "sensor/imu"
SENSOR_SCAN = "sensor/scan"
SENSOR_SONAR = "sensor/sonar"
SENSOR_UWB = "sensor/uwb"
SENSOR_UWB_ANCHORS = "sensor/uwb_anchors"
STATE_POSE = "state/pose"
STATE_UWB_FIX = "state/uwb_fix"
STATE_VEHICLE_POSE = "state/vehicle_pose"
SLAM_POSE = "slam/pose"
MAP_GRID = "map/grid"
NAV_GOAL = "nav/goal"
NAV_VELOCITY = "nav/velocity"
NAV_STATUS = "nav/status"
FLIGHT_STATUS = "flight/status"
MISSION_COMMAND = "mission/command"
MISSION_STATUS = "mission/status"
METRICS_SUMMARY = "metrics/summary"
STATUS_GROUP = "status"
SYNC_GROUP = "sync"
# the only services that take the sim's ground truth (sim/truth, sim/collision): the sensors and the metrics
TRUTH_READERS = ("sensors", "metrics")

# The service that normally publishes each topic. The lockstep runtime uses it to know whose progress an
# input depends on; a stack that swaps a producer (bridge_mavlink for sim + sensors) maps it in the config.
PRODUCERS: dict[str, str] = {
    CMD_VEL: "flight",
    CMD_ARM: "flight",
    SIM_TRUTH: "sim",
    SIM_CLOCK: "sim",
    SIM_COLLISION: "sim",
    SENSOR_IMU: "sensors",
    SENSOR_SCAN: "sensors",
    SENSOR_SONAR: "sensors",
    SENSOR_UWB: "sensors",
    SENSOR_UWB_ANCHORS: "sensors",
    STATE_POSE: "estimator",
    STATE_UWB_FIX: "estimator",
    SLAM_POSE: "mapper",
    MAP_GRID: "mapper",
    NAV_GOAL: "navigation",
    NAV_VELOCITY: "navigation",
    NAV_STATUS: "navigation",
    FLIGHT_STATUS: "flight",
    MISSION_COMMAND: "mission",
    MISSION_STATUS: "mission",
    METRICS_SUMMARY: "metrics",
}

# Topics whose last message outlives its publisher: the supervisor's router keeps a copy of each and answers
# queries for it (as a latched publisher does), so a restarted service can resume from the stack's state —
# the mission from its own last status and command, flight from its status, the mission's command and the
# navigator's goal (docs/architecture.md, "Restarts"). Progress reports (SYNC_GROUP) are kept too.
RETAINED_TOPICS: tuple[str, ...] = (MISSION_STATUS, MISSION_COMMAND, FLIGHT_STATUS, NAV_STATUS, NAV_GOAL,
                                    SENSOR_UWB_ANCHORS)

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
_TOPIC = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_name(kind: str, name: str) -> str:
    """A vehicle or service name: letters, digits, '_' and '-' only (no '/', '*', '$', '@')."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"invalid {kind} name {name!r}: use letters, digits, '_' and '-'")
    return name


class Keys:
    """Builds the key expressions of one vehicle."""

    def __init__(self, vehicle: str = "uav1") -> None:
        self.vehicle = check_name("vehicle", vehicle)
        self.prefix = f"{ROOT}/{vehicle}/"

    def data(self, topic: str) -> str:
        """Data key of a topic ("sensor/scan" → "quadscout/uav1/sensor/scan"); wildcards allowed."""
        if not (_TOPIC.match(topic) or topic in ("**", "*/*")) and "*" not in topic:
            raise ValueError(f"invalid topic {topic!r}")
        return self.prefix + topic

    def liveliness(self, service: str) -> str:
        return f"@{ROOT}/{self.vehicle}/node/{check_name('service', service)}"

    def liveliness_all(self) -> str:
        return f"@{ROOT}/{self.vehicle}/node/*"

    def heartbeat(self, service: str) -> str:
        return self.prefix + f"{STATUS_GROUP}/{check_name('service', service)}"

    def progress(self, service: str) -> str:
        return self.prefix + f"{SYNC_GROUP}/{check_name('service', service)}"

    def all_data(self) -> str:
        return self.prefix + "**"

    def topic_of(self, key: str) -> str:
        """The topic part of one of this vehicle's data keys."""
        if not key.startswith(self.prefix):
            raise ValueError(f"key {key!r} is not under {self.prefix}")
        return key[len(self.prefix):]


def split_key(key: str) -> tuple[str, str]:
    """(vehicle, topic) of any quadscout data key."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"key {key!r} is not a quadscout data key")
    return parts[1], parts[2]


def service_of_liveliness(key: str) -> str:
    """The service name in a liveliness key '@quadscout/<vehicle>/node/<service>'."""
    return key.rsplit("/", 1)[-1]
