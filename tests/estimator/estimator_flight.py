"""A scripted flight against the real sim + sensors + estimator processes (for the e2e tests and the benchmark).

`run_flight()` starts `sim`, `sensors` and `estimator` with `quadscout.supervisor.Supervisor` on a private
router port and vehicle name, and runs two nodes of the stack inside this process:

- "flight": the flight controller of this test. A 20 Hz sim-time timer sends cmd/arm and world-frame cmd/vel
  that follow a list of waypoints (closed on sim/truth: the thing under test is the estimator, so the
  flight itself must not depend on it), with a slow yaw oscillation so that yaw is exercised. It also
  records sim/truth, state/pose, state/uwb_fix and the sensor messages (for the offline replays).
- "mapper" (only with `slam=True`): a synthetic scan matcher, truth + N(0, sigma) at 40 Hz, stamped with the
  truth's stamp. It comes after the estimator in `stack.services`, so slam/pose is the feedback edge the
  runtime handles at stamp + lockstep_delay, as with the real mapper.

Both are in `stack.services` (so the sim waits for them: lockstep), but the supervisor does not spawn them.
"""

from __future__ import annotations

import contextlib
import io
import math
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from estimator_synthetic import StateTrace  # next to this file (tests/estimator is on the path)

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import load_config
from quadscout.common.geometry import quat_to_rpy, wrap_angle
from quadscout.common.node import Node
from quadscout.supervisor import Supervisor

# Start 0 of map2_obstacles is (2.5, 2.5), in the south-west corner of the outer corridor. The path goes
# east along the south corridor, where the ring's anchors (3-5, at x = 5.4 inside the ring) are behind its
# wall (NLOS), turns north through the ring's south doorway (x 8-11.2), flies round inside the ring's west
# part (anchors 3-5 in line of sight, the south ones now behind the wall) and comes back the same way.
FLIGHT_ALT = 0.8
PATH_MAP2 = [(2.5, 2.5), (9.6, 2.6), (9.6, 7.0), (7.0, 7.2), (7.0, 10.5), (6.6, 7.0), (9.4, 6.8), (9.5, 2.4),
             (4.0, 2.4)]

IN_PROCESS = ("flight", "mapper")


@dataclass
class FlightLog:
    """What the in-process nodes saw. Arrays are stacked per message, in arrival (= stamp) order."""

    truth_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pose_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pose_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 11, 11)))
    state_names: list[str] = field(default_factory=list)
    fixes: list = field(default_factory=list)  # M.UwbFix
    imu: list = field(default_factory=list)  # M.Imu
    uwb: list = field(default_factory=list)  # M.UwbRanges
    sonar: list = field(default_factory=list)  # M.Range
    anchors: M.UwbAnchors | None = None
    heartbeat: dict = field(default_factory=dict)  # the estimator's last heartbeat counters
    heartbeat_stamp: float = math.nan  # the sim stamp that heartbeat's counters are up to (its last_stamp)
    finished: bool = False  # the path was flown to its end
    t_end: float = math.inf  # sim time the path's end was reached (then it lands)
    wall_s: float = 0.0
    sim_s: float = 0.0
    output: str = ""  # the stack's console output

    def matched(self, t0: float = 1.0):
        """(truth index, pose index) pairs of equal stamps, poses from t0 s after the first one to the end of
        the path (the landing after it is not part of the flight: on the floor the sonar reads its minimum)."""
        if len(self.pose_t) == 0:
            return np.zeros(0, int), np.zeros(0, int)
        start = self.pose_t[0] + t0
        ti = {round(t, 6): i for i, t in enumerate(self.truth_t)}
        pairs = [(ti[round(t, 6)], j) for j, t in enumerate(self.pose_t)
                 if start <= t <= self.t_end and round(t, 6) in ti]
        if not pairs:
            return np.zeros(0, int), np.zeros(0, int)
        a = np.array(pairs)
        return a[:, 0], a[:, 1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _TestSupervisor(Supervisor):
    """Starts only the real services. `flight` and `mapper` have no main of their own here (the config check
    of the children insists on one for every name in stack.services), so the children load the config without
    that check."""

    def _command(self, name: str) -> list[str]:
        code = ("import sys, quadscout.common.config as c; _load = c.load_config; "
                "c.load_config = lambda p=None, o=(), **k: _load(p, o, check_services=False); "
                f"from quadscout.services.{name}.main import main; sys.exit(main(sys.argv[1:]))")
        python, _, _, *args = super()._command(name)  # [python, -m, module, --config, …, its credential]
        return [python, "-c", code, *args]


class _Flight:
    """The scripted flight controller and recorder (node "flight")."""

    def __init__(self, node: Node, path: list[tuple[float, float]], speed: float, record_sensors: bool) -> None:
        self.node = node
        self.path = [(x, y, FLIGHT_ALT) for x, y in path]
        self.speed = speed
        self.wp = 0
        self.pos: np.ndarray | None = None
        self.done = threading.Event()
        self.t_done = math.inf
        self.rec: dict[str, list] = {k: [] for k in ("tt", "tp", "tv", "tyaw", "pt", "pp", "pv", "pyaw", "pc")}
        self.log = FlightLog()
        node.subscribe(K.SIM_TRUTH, self.on_truth)
        node.subscribe(K.STATE_POSE, self.on_pose)
        node.subscribe(K.STATE_UWB_FIX, self.log.fixes.append)
        if record_sensors:
            node.subscribe(K.SENSOR_UWB_ANCHORS, self.on_anchors, latched=True)
            node.subscribe(K.SENSOR_IMU, self.log.imu.append)
            node.subscribe(K.SENSOR_UWB, self.log.uwb.append)
            node.subscribe(K.SENSOR_SONAR, self.log.sonar.append)
        node.timer(0.05, self.on_tick)

    def on_anchors(self, msg: M.UwbAnchors) -> None:
        self.log.anchors = msg

    def on_truth(self, msg: M.Truth) -> None:
        r = self.rec
        self.pos = np.asarray(msg.position, float)
        r["tt"].append(msg.header.stamp)
        r["tp"].append(self.pos)
        r["tv"].append(np.asarray(msg.velocity, float))
        r["tyaw"].append(quat_to_rpy(msg.orientation)[2])

    def on_pose(self, msg: M.PoseEstimate) -> None:
        r = self.rec
        r["pt"].append(msg.header.stamp)
        r["pp"].append(np.asarray(msg.position, float))
        r["pv"].append(np.asarray(msg.velocity, float))
        r["pyaw"].append(msg.yaw)
        r["pc"].append(np.asarray(msg.covariance, float))
        if not self.log.state_names:
            self.log.state_names = list(msg.state_names)

    def on_tick(self, t: float) -> None:
        node = self.node
        if self.pos is None:
            return
        node.publish(K.CMD_ARM, M.ArmCommand(node.header(), True))
        if self.wp >= len(self.path):
            cmd = (0.0, 0.0, -0.3 if self.pos[2] > 0.15 else 0.0, 0.0)
            if not self.done.is_set():
                self.done.set()
                self.t_done = t
        else:
            goal = np.array(self.path[self.wp])
            d = goal - self.pos
            if self.wp == 0:  # take-off: climb over the start first
                if abs(d[2]) < 0.1:
                    self.wp += 1
                v = np.array([0.5 * d[0], 0.5 * d[1], float(np.clip(1.0 * d[2], -0.5, 0.5))])
            else:
                h = math.hypot(d[0], d[1])
                if h < 0.25:
                    self.wp += 1
                vh = d[:2] * min(self.speed / max(h, 1e-6), 1.5)  # slows down over the last ~0.5 m
                v = np.array([vh[0], vh[1], float(np.clip(1.0 * d[2], -0.5, 0.5))])
            # a slow yaw oscillation (+-0.5 rad): yaw must be tracked, not just held
            cmd = (float(v[0]), float(v[1]), float(v[2]), 0.5 * 0.4 * math.cos(0.4 * t))
        msg = M.VelocityCommand(M.Header(t, 0, "world"), *cmd)
        node.publish(K.CMD_VEL, msg)

    def finish(self) -> FlightLog:
        r, lg = self.rec, self.log
        n = min(len(r["tt"]), len(r["tp"]))
        lg.truth_t = np.array(r["tt"][:n])
        lg.truth_p = np.array(r["tp"][:n]).reshape(-1, 3)
        lg.truth_v = np.array(r["tv"][:n]).reshape(-1, 3)
        lg.truth_yaw = np.array(r["tyaw"][:n])
        m = len(r["pc"])
        lg.pose_t = np.array(r["pt"][:m])
        lg.pose_p = np.array(r["pp"][:m]).reshape(-1, 3)
        lg.pose_v = np.array(r["pv"][:m]).reshape(-1, 3)
        lg.pose_yaw = np.array(r["pyaw"][:m])
        lg.pose_cov = np.array(r["pc"][:m]).reshape(m, *(np.shape(r["pc"][0]) if m else (11, 11)))
        return lg


class _SlamSource:
    """Node "mapper": truth + N(0, diag(sigma_xy, sigma_xy, sigma_yaw)) every 1/rate s, stamped as the truth."""

    def __init__(self, node: Node, seed: int, sigma_xy: float, sigma_yaw: float, rate: float) -> None:
        self.node = node
        self.rng = np.random.default_rng([seed, 4242])
        self.sig = np.array([sigma_xy, sigma_xy, sigma_yaw])
        self.every = max(1, round(200.0 / rate))
        self.k = 0
        node.subscribe(K.SIM_TRUTH, self.on_truth)

    def on_truth(self, msg: M.Truth) -> None:
        self.k += 1
        if self.k % self.every:
            return
        yaw = quat_to_rpy(msg.orientation)[2]
        e = self.rng.normal(0.0, self.sig)
        cov = np.diag(self.sig**2)
        node = self.node
        node.publish(K.SLAM_POSE, M.SlamPose(node.header("world"), float(msg.position[0] + e[0]),
                                             float(msg.position[1] + e[1]), float(wrap_angle(yaw + e[2])), cov,
                                             1.0))


def _spin(node: Node) -> None:
    node.start()
    node.run()


def run_flight(mode: str = "ranges", *, nlos: bool = True, slam: bool = False, seed: int = 0,
               path: list[tuple[float, float]] | None = None, speed: float = 0.8, sim_limit: float = 90.0,
               wall_timeout: float = 110.0, record_sensors: bool = False, sigma_uwb: float = 0.1,
               slam_sigma_xy: float = 0.03, slam_sigma_yaw: float = math.radians(0.5),
               extra: list[str] | None = None) -> FlightLog:
    """Fly `path` (default PATH_MAP2) in map2_obstacles with the real sim, sensors and estimator; see module doc.

    Ends when the path is flown (plus 1 s of hover), at `sim_limit` s of sim time or after `wall_timeout` wall
    seconds, whichever comes first; the stack is always stopped."""
    services = ["sim", "sensors", "estimator", *(["mapper"] if slam else []), "flight"]
    port = _free_port()
    overrides = [
        f"stack.seed={seed}",
        f"estimator.uwb_mode=\"{mode}\"",
        f"sensors.uwb.sigma_los={sigma_uwb}",
        # nothing here reads the scan: a light lidar keeps the sensors process (the bottleneck) fast
        "sensors.lidar.rate=5.0", "sensors.lidar.n_beams=32",
        *([] if nlos else ["sensors.uwb.nlos_bias_min=0.0", "sensors.uwb.nlos_bias_max=0.0",
                           f"sensors.uwb.sigma_nlos={sigma_uwb}"]),
        *(extra or []),
    ]
    text = "\n".join([
        "[stack]",
        f'vehicle = "est{port}"',
        'map = "map2_obstacles"',
        "start = 0",
        'rtf = "max"',
        "lockstep = true",
        f"services = {services!r}".replace("'", '"'),
        'required = ["sim", "sensors", "estimator"]',
        "stall_timeout = 20.0",
        "[zenoh]",
        'mode = "client"',
        f'connect = ["tcp/127.0.0.1:{port}"]',
        f'router_listen = ["tcp/127.0.0.1:{port}"]',
        "[supervisor]",
        "start_timeout = 60.0",
        "restart_limit = 0",
        "grace_period = 2.0",
        "",
    ])
    out = io.StringIO()
    t_wall = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="est_e2e_") as tmp:
        cfg_path = Path(tmp) / "stack.toml"
        cfg_path.write_text(text)
        cfg = load_config(cfg_path, overrides, check_services=False)
        sup = _TestSupervisor(cfg, config_path=str(cfg_path), overrides=overrides, out=out, color=False)
        for name in IN_PROCESS:
            sup.children.pop(name, None)
        nodes: list[Node] = []
        threads: list[threading.Thread] = []
        flight = None
        try:
            sup.start()
            fnode = Node("flight", sup.config_for("flight"))
            nodes.append(fnode)
            flight = _Flight(fnode, path or PATH_MAP2, speed, record_sensors)
            if slam:
                snode = Node("mapper", sup.config_for("mapper"))
                nodes.append(snode)
                _SlamSource(snode, seed, slam_sigma_xy, slam_sigma_yaw, 40.0)
            for n in nodes:
                th = threading.Thread(target=_spin, args=(n,), name=f"node-{n.service}", daemon=True)
                th.start()
                threads.append(th)
            deadline = t_wall + wall_timeout
            hb_key = K.Keys(cfg.stack.vehicle).heartbeat("estimator")
            last_hb: dict = {}
            last_hb_stamp = [math.nan]

            def on_hb(sample) -> None:
                with contextlib.suppress(Exception):
                    msg = M.decode(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))
                    last_hb.update(msg.counters)
                    last_hb_stamp[0] = msg.last_stamp

            hb_sub = fnode.bus.session.declare_subscriber(hb_key, on_hb)
            while time.monotonic() < deadline:
                if flight.done.wait(0.2) and fnode.now >= flight.t_done + 1.0:
                    break
                if fnode.now >= sim_limit or not sup.poll():
                    break
            time.sleep(1.2)  # one more estimator heartbeat
            hb_sub.undeclare()
            flight.log.heartbeat = dict(last_hb)
            flight.log.heartbeat_stamp = last_hb_stamp[0]
        finally:
            for n in nodes:
                n.stop()
            for th in threads:
                th.join(timeout=5.0)
            for n in nodes:
                with contextlib.suppress(Exception):
                    n.close()
            sup.stop()
    lg = flight.finish() if flight is not None else FlightLog()
    lg.finished = flight is not None and flight.done.is_set()
    lg.t_end = flight.t_done if flight is not None else math.inf
    lg.wall_s = time.monotonic() - t_wall
    lg.sim_s = float(lg.truth_t[-1]) if len(lg.truth_t) else 0.0
    lg.output = out.getvalue()
    return lg


# --- metrics ----------------------------------------------------------------------------------------------
def horizontal_rmse(lg: FlightLog, t0: float = 1.0) -> float:
    ti, pi = lg.matched(t0)
    e = lg.pose_p[pi, :2] - lg.truth_p[ti, :2]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def yaw_rmse(lg: FlightLog, t0: float = 1.0) -> float:
    ti, pi = lg.matched(t0)
    e = wrap_angle(lg.pose_yaw[pi] - lg.truth_yaw[ti])
    return float(np.sqrt(np.mean(e * e)))


def nees(lg: FlightLog, every: float = 5.0, t0: float = 2.0, idx=(0, 1, 2, 3, 4, 5, 6)) -> np.ndarray:
    """NEES over the states `idx` (default position, velocity, yaw), sampled every `every` s of sim time."""
    ti, pi = lg.matched(t0)
    if len(pi) == 0:
        return np.zeros(0)
    out, next_t = [], lg.pose_t[pi[0]]
    idx = list(idx)
    for a, b in zip(ti, pi, strict=True):
        if lg.pose_t[b] + 1e-9 < next_t:
            continue
        next_t = lg.pose_t[b] + every
        x = np.concatenate([lg.pose_p[b], lg.pose_v[b], [lg.pose_yaw[b]]])
        xt = np.concatenate([lg.truth_p[a], lg.truth_v[a], [lg.truth_yaw[a]]])
        e = x - xt
        e[6] = wrap_angle(e[6])
        e = e[[i for i in idx]]
        P = lg.pose_cov[b][np.ix_(idx, idx)]
        out.append(float(e @ np.linalg.solve(P, e)))
    return np.array(out)


# --- offline replay of recorded sensor messages ---------------------------------------------------------
def replay(lg: FlightLog, params, *, uwb_gap: tuple[float, float] | None = None):
    """Feed the recorded sensor messages of a run (record_sensors=True) to a fresh Estimator, in the order the
    service handles them (stamp, then subscription order imu, uwb, sonar), leaving out UWB epochs stamped
    inside `uwb_gap` (t0, t1). Returns (stamps, positions (N, 3), velocities (N, 3), yaws, covariances
    (N, 11, 11)) after each accepted IMU sample, and the estimator."""
    from quadscout.services.estimator.ekf import Estimator

    est = Estimator(params)
    est.set_anchors(lg.anchors.anchor_ids.tolist(), lg.anchors.positions)
    events = [(m.header.stamp, 0, k, m) for k, m in enumerate(lg.imu)]
    events += [(m.header.stamp, 1, k, m) for k, m in enumerate(lg.uwb)]
    events += [(m.header.stamp, 2, k, m) for k, m in enumerate(lg.sonar)]
    events.sort(key=lambda e: (e[0], e[1], e[2]))
    trace = StateTrace()
    for stamp, kind, _, m in events:
        if kind == 0:
            if est.on_imu(stamp, m.specific_force, m.angular_rate, m.roll, m.pitch, m.yaw):
                trace.record(est.state())
        elif kind == 1:
            if uwb_gap is not None and uwb_gap[0] <= stamp < uwb_gap[1]:
                continue
            est.on_uwb(stamp, m.anchor_ids.tolist(), m.ranges)
        else:
            est.on_sonar_reading(stamp, m.range, m.min_range, m.max_range)
    return (np.array(trace.t), np.array(trace.pos).reshape(-1, 3), np.array(trace.vel).reshape(-1, 3),
            np.array(trace.yaw), np.array(trace.P), est)


def truth_at(lg: FlightLog, stamps: np.ndarray, velocity: bool = False):
    """Truth position (N, 3) and yaw (N,) at the given stamps (truth and IMU share stamps); with
    velocity=True, (position, velocity, yaw)."""
    idx = np.searchsorted(lg.truth_t, stamps - 1e-7)
    idx = np.clip(idx, 0, len(lg.truth_t) - 1)
    if velocity:
        return lg.truth_p[idx], lg.truth_v[idx], lg.truth_yaw[idx]
    return lg.truth_p[idx], lg.truth_yaw[idx]
