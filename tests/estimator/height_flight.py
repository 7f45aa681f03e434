"""Vertical flights for the height tests (test_estimator_height.py): a path over furniture in a world, the
sensors service's own sonar model over it (the 20° cone, the nearest echo, 1-inch quantisation, noise, the
6-inch minimum) in its harsher form, every face echoing, a desk's side too (`side_echoes`); an exact IMU for a
level vehicle with the sensors' white noise and a constant bias, and UWB ranges (σ 0.1 m) to the anchors of
estimator_synthetic (0.3–2.5 m high).

The vehicle stays level (roll = pitch = 0, yaw 0): the IMU measures f = a + g e_z in the body frame, which is
what a level IMU on any vehicle measures; the height logic under test does not depend on how the vehicle tilts.
`accel_override` replaces the true acceleration over stretches of time: an impact whose few milliseconds the IMU
misses, or a free fall.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from estimator_synthetic import ANCHOR_IDS, ANCHORS

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import GRAVITY
from quadscout.common.world import World, load_world
from quadscout.services.estimator.ekf import Estimator
from quadscout.services.sensors.params import SonarParams
from quadscout.services.sensors.raycast import Raycaster
from quadscout.services.sensors.sonar import Sonar

REST = VehicleParams().rest_height  # the body origin standing on the floor (m)


def furniture_world(tmp: Path, boxes: list[tuple[float, float, float, float, float]]) -> World:
    """A 16 x 12 m room round the anchors with boxes (centre x, y; size x, y; height, m) on the floor."""
    text = ['name = "height"', "floor_area = 192.0",
            '[[walls]]\nfrom = [-2.0, -2.0]\nto = [14.0, -2.0]', '[[walls]]\nfrom = [14.0, -2.0]\nto = [14.0, 10.0]',
            '[[walls]]\nfrom = [14.0, 10.0]\nto = [-2.0, 10.0]', '[[walls]]\nfrom = [-2.0, 10.0]\nto = [-2.0, -2.0]']
    for cx, cy, sx, sy, h in boxes:
        text.append(f"[[boxes]]\ncenter = [{cx}, {cy}]\nsize = [{sx}, {sy}]\nheight = {h}")
    for i, a in zip(ANCHOR_IDS, ANCHORS, strict=True):
        text.append(f"[[anchors]]\nid = {i}\nposition = [{a[0]}, {a[1]}, {a[2]}]")
    text.append("[[starts]]\nposition = [1.0, 4.0]")
    path = tmp / "height.toml"
    path.write_text("\n".join(text) + "\n")
    return load_world(path)


def smooth_step(t, t0: float, t1: float, a: float, b: float):
    """From a (before t0) to b (after t1), with zero velocity and acceleration at both ends (a quintic)."""
    s = np.clip((np.asarray(t, float) - t0) / (t1 - t0), 0.0, 1.0)
    return a + (b - a) * s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


DESK = 0.75  # m
# a row of five desks along y = 4: 1.2 m long, 0.6 m deep, 0.6 m apart (x 2.0 .. 10.4)
DESKS = [(2.6 + 1.8 * k, 4.0, 1.2, 0.6, DESK) for k in range(5)]


def along_the_row(speed: float, z: float = 1.2) -> tuple[Callable[[np.ndarray], np.ndarray], float]:
    """Hold z (m) and fly from x = 0.5 to 12 along DESKS at `speed` (m/s, starting and stopping smoothly):
    (path, duration in s)."""
    t_end = 1.0 + 11.5 / speed + 1.0

    def path(t):
        x = smooth_step(t, 1.0, t_end - 1.0, 0.5, 12.0)
        return np.stack([x, np.full_like(t, 4.0), np.full_like(t, z)], axis=-1)

    return path, t_end + 1.0


@dataclass
class HeightFlight:
    events: list  # (stamp, order, kind, payload), sorted
    t: np.ndarray  # IMU stamps (s)
    pos: np.ndarray  # (n, 3) the body origin (m)
    vel: np.ndarray
    sonar: np.ndarray  # (m, 2): stamp, range (m)


def make_flight(world: World, path: Callable[[np.ndarray], np.ndarray], duration: float, seed: int = 0,
                accel_bias=(0.05, -0.04, 0.08), accel_override: Callable[[np.ndarray], np.ndarray] | None = None,
                uwb_sigma: float = 0.1, uwb_bias: dict[int, float] | None = None) -> HeightFlight:
    """Sensor events of a flight along path(t) -> (n, 3) body origin positions (m).

    accel_override(t) -> (n, 3) with NaN where the true acceleration stands: what the IMU measures instead.
    uwb_bias: anchor id -> a constant added to its ranges (m), as a blocked line of sight gives."""
    rng = np.random.default_rng(seed)
    rate, dt, h = 200.0, 0.005, 1e-3
    n = int(round(duration * rate))
    t = np.arange(1, n + 1) * dt
    pos = path(t)
    vel = (path(t + h) - path(t - h)) / (2 * h)
    acc = (path(t + h) - 2 * pos + path(t - h)) / (h * h)
    if accel_override is not None:
        o = accel_override(t)
        acc = np.where(np.isnan(o), acc, o)
    f = acc + np.array([0.0, 0.0, GRAVITY]) + np.asarray(accel_bias) + rng.normal(0, 0.004 * math.sqrt(rate), (n, 3))
    w = np.array([0.0, 0.0, 0.003]) + rng.normal(0, 3.4e-4 * math.sqrt(rate), (n, 3))
    events = [(t[k], 0, "imu", (t[k], f[k], w[k], 0.0, 0.0, 0.0)) for k in range(n)]
    sonar = Sonar(Raycaster(world), SonarParams(side_echoes=True))  # the harsher model: desks' sides echo
    q = np.array([0.0, 0.0, 0.0, 1.0])
    son = []
    for k in range(0, n, 10):  # 20 Hz
        r = sonar.measure(pos[k], q, rng)
        son.append((t[k], r.range))
        events.append((t[k], 1, "sonar", (t[k], r.range, r.min_range, r.max_range)))
    tag = pos + np.array(VehicleParams().uwb_mount)
    bias = np.array([(uwb_bias or {}).get(i, 0.0) for i in ANCHOR_IDS])
    for k in range(0, n, 20):  # 10 Hz
        r = np.linalg.norm(ANCHORS - tag[k], axis=1) + bias + rng.normal(0, uwb_sigma, len(ANCHORS))
        events.append((t[k], 2, "uwb", (t[k], list(ANCHOR_IDS), r)))
    events.sort(key=lambda e: (e[0], e[1]))
    return HeightFlight(events, t, pos, vel, np.array(son))


@dataclass
class HeightRun:
    t: np.ndarray
    z: np.ndarray  # estimated altitude (m)
    vz: np.ndarray
    xy: np.ndarray
    ground_level: np.ndarray  # estimated height of the surface under the sonar (m)
    on_ground: np.ndarray  # bool
    true_pos: np.ndarray
    true_vel: np.ndarray

    def z_error(self) -> np.ndarray:
        return self.z - self.true_pos[:, 2]


def fly(est: Estimator, flight: HeightFlight, events: slice = slice(None)) -> HeightRun:
    """Feed the flight's events (or the slice `events` of them, to fly it in parts) to the estimator; the
    estimate after every IMU sample once initialised."""
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    rec, idx = [], []
    k = len([e for e in flight.events[:events.start or 0] if e[2] == "imu"]) - 1
    for _, _, kind, payload in flight.events[events]:
        if kind == "imu":
            k += 1
            if est.on_imu(*payload):
                s = est.state()
                rec.append((s.stamp, s.position[2], s.velocity[2], s.position[0], s.position[1], s.ground_level,
                            s.on_ground))
                idx.append(k)
        elif kind == "sonar":
            est.on_sonar_reading(*payload)
        else:
            est.on_uwb(*payload)
    a = np.array(rec)
    i = np.array(idx, dtype=int)
    return HeightRun(a[:, 0], a[:, 1], a[:, 2], a[:, 3:5], a[:, 5], a[:, 6].astype(bool), flight.pos[i],
                     flight.vel[i])
