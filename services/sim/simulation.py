"""The simulator core: a pybullet rigid-body quadrotor in a static world, driven by its own autopilot.

pybullet runs in DIRECT mode on a client of its own (never the GUI, never the default client), so several
Simulations can live in one process. Each physics step (default 400 Hz):

  1. the command in force: the last accepted cmd/vel, or zero velocity ("hover in place") when none was
     accepted for `cmd_timeout` s of sim time (the failsafe);
  2. armed: the cascaded controller (controller.py) -> thrust and torques -> mixer -> four rotor commands;
     disarmed: the rotors are commanded to zero and the integrators are cleared;
  3. each rotor follows its command through a first-order lag (vehicle.py);
  4. forces and torques of eqs. 3.30–3.35 are applied as external wrenches: rotor thrust along body z, rotor
     torques, quadratic drag of the air-relative velocity and of the body rate (eqs. 3.33–3.34), an optional
     seeded gust; gravity (eq. 3.35) is pybullet's. pybullet's own velocity damping is switched off, so the
     drag is only ours;
  5. pybullet integrates (semi-implicit Euler, contacts solved against the static world);
  6. the new state is read once; the acceleration is (v_k - v_{k-1}) / dt, exactly the acceleration the
     integrator applied, contact forces included (what an IMU would feel);
  7. contacts become collision events (collisions.py).

The static world is one compound body (every wall and box as a box, every cylinder as a cylinder) plus the
floor plane: bullet's broadphase then sees two static objects instead of hundreds, which keeps a step ~5 µs.
A contact point on the compound is named by the nearest solid to it ('wall i', 'box j', 'cylinder k': indices
into world.walls, world.boxes, world.cylinders).

Nothing depends on wall-clock time: time is the step count over physics_hz, the gust noise comes from a
numpy Generator seeded by `seed`, and pybullet is deterministic for the same inputs, so the same seed, config
and command sequence give the same trajectory bit for bit.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numba
import numpy as np
import pybullet as pb

from quadscout.common.geometry import GRAVITY
from quadscout.common.grids import GridSpec
from quadscout.services.sim.collisions import CollisionEvent, ContactTracker
from quadscout.services.sim.controller import GAIN_ORDER, cascaded_pid, pack_gains
from quadscout.services.sim.params import SimParams
from quadscout.services.sim.vehicle import (
    HECTOR,
    VehicleConstants,
    drag_body,
    mix,
    motor_lag_gain,
    rotor_wrench,
)


@dataclass(slots=True)
class Truth:
    """Ground-truth state at `stamp` (sim time, s).

    position: m, world ENU (the centre of mass); orientation: quaternion (x, y, z, w), body FLU -> world;
    velocity: m/s, world; acceleration: m/s², world, the true linear acceleration (gravity not included: at
    rest it is zero; an IMU measures R^T (acceleration - g_vec)); angular_rate: rad/s, body frame; armed:
    motors on. A new object per call, to be treated as read-only (not frozen: a frozen dataclass costs 5x as
    much to build, and truth is read 200 times a sim second).
    """

    stamp: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]
    angular_rate: tuple[float, float, float]
    armed: bool


def _quat_to_rows(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    """Row-major 3x3 body->world rotation (9 floats) of a quaternion (x, y, z, w), as common.geometry."""
    x, y, z, w = q
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    )


# layout of the packed parameter array P of the compiled step: scalars, then gains, then vehicle constants
_P_DT, _P_LAG, _P_WIND, _P_GRID, _P_REACH, _P_FLOOR_REACH = 0, 1, 2, 5, 10, 11
_P_GAINS = 12
_NG = len(GAIN_ORDER)
# layout of the state array S: controller integrators (6), setpoints (5), rotor thrusts (4)
_S_INTEG, _S_SP, _S_MOTORS = 0, 6, 11
# contacts are queried only where the clearance map says a solid or the floor may be within reach
_CLEARANCE_RES = 0.1  # m, cell of the clearance map
_CONTACT_MARGIN = 0.1  # m, beyond the vehicle's bounding sphere (>> one step's travel: 3 m/s / 400 Hz)


@numba.njit(cache=True)
def _step_kernel(armed, cmd, pos, q, v, w, v_prev, P, S, R, clearance):
    """Steps 2-4 of the module docstring: controller, mixer, rotor lag, drag -> world force and torque; and
    whether the vehicle is near enough to a solid or the floor for contacts to be possible.

    cmd (vx, vy, vz, yaw_rate, world): world 0.0 = heading frame, 1.0 = world frame. pos, q: position and
    quaternion (x, y, z, w); v, w: world velocity and angular velocity; v_prev: the velocity one step
    before (the acceleration is (v - v_prev) / dt). P: packed parameters (layout _P_*), S: state (layout
    _S_*, updated in place), R: (3, 3) scratch for the rotation, clearance: (ny, nx) distance (m) from
    each cell centre to the nearest solid footprint.
    Returns (fx, fy, fz, mx, my, mz, near): world frame, N and N m; near is False only when no contact can
    happen in this step.
    """
    dt, lag = P[_P_DT], P[_P_LAG]
    gp = P[_P_GAINS : _P_GAINS + _NG]
    vp = P[_P_GAINS + _NG :]
    integ = S[_S_INTEG:_S_SP]
    sp = S[_S_SP:_S_MOTORS]
    motors = S[_S_MOTORS : _S_MOTORS + 4]
    x, y, z, qw = q
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * qw), 2 * (x * z + y * qw)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + z * qw), 1 - 2 * (x * x + z * z), 2 * (y * z - x * qw)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - y * qw), 2 * (y * z + x * qw), 1 - 2 * (x * x + y * y)
    # body rates w_b = R^T w
    wbx = R[0, 0] * w[0] + R[1, 0] * w[1] + R[2, 0] * w[2]
    wby = R[0, 1] * w[0] + R[1, 1] * w[1] + R[2, 1] * w[2]
    wbz = R[0, 2] * w[0] + R[1, 2] * w[1] + R[2, 2] * w[2]
    fmax, L, km = 0.25 * vp[11], vp[12], vp[13]

    if armed:
        cvx, cvy = cmd[0], cmd[1]
        if cmd[4] != 0.0:  # a world-frame command: into the heading frame, at this step's yaw
            yaw = math.atan2(R[1, 0], R[0, 0])
            cy, sy = math.cos(yaw), math.sin(yaw)
            cvx, cvy = cy * cmd[0] + sy * cmd[1], -sy * cmd[0] + cy * cmd[1]
        t, tx, ty, tz = cascaded_pid(
            dt,
            cvx,
            cvy,
            cmd[2],
            cmd[3],
            R,
            v[0],
            v[1],
            v[2],
            (v[0] - v_prev[0]) / dt,
            (v[1] - v_prev[1]) / dt,
            (v[2] - v_prev[2]) / dt,
            wbx,
            wby,
            wbz,
            gp,
            vp,
            integ,
            sp,
        )
        f0, f1, f2, f3 = mix(t, tx, ty, tz, fmax, L, km)
    else:
        f0 = f1 = f2 = f3 = 0.0
    # rotor lag, exact discretisation of df/dt = (f_cmd - f) / tau
    motors[0] += lag * (f0 - motors[0])
    motors[1] += lag * (f1 - motors[1])
    motors[2] += lag * (f2 - motors[2])
    motors[3] += lag * (f3 - motors[3])
    T, mtx, mty, mtz = rotor_wrench(motors[0], motors[1], motors[2], motors[3], L, km)
    # drag of the air-relative velocity, body frame (eq. 3.33), and of the body rate (eq. 3.34)
    rx, ry, rz = v[0] - P[_P_WIND], v[1] - P[_P_WIND + 1], v[2] - P[_P_WIND + 2]
    vbx = R[0, 0] * rx + R[1, 0] * ry + R[2, 0] * rz
    vby = R[0, 1] * rx + R[1, 1] * ry + R[2, 1] * rz
    vbz = R[0, 2] * rx + R[1, 2] * ry + R[2, 2] * rz
    dfx, dfy, dfz, dmx, dmy, dmz = drag_body(
        vbx, vby, vbz, wbx, wby, wbz, vp[4], vp[5], vp[6], vp[7], vp[8], vp[9]
    )
    fbx, fby, fbz = dfx, dfy, T + dfz
    mbx, mby, mbz = mtx + dmx, mty + dmy, mtz + dmz
    # near: the cell's clearance (or the height) is below the vehicle's reach (bounding sphere + margins)
    near = pos[2] < P[_P_FLOOR_REACH]
    if not near:
        ix = int(math.floor((pos[0] - P[_P_GRID]) * P[_P_GRID + 2]))
        iy = int(math.floor((pos[1] - P[_P_GRID + 1]) * P[_P_GRID + 2]))
        if 0 <= ix < clearance.shape[1] and 0 <= iy < clearance.shape[0]:
            near = clearance[iy, ix] < P[_P_REACH]
    return (
        R[0, 0] * fbx + R[0, 1] * fby + R[0, 2] * fbz,
        R[1, 0] * fbx + R[1, 1] * fby + R[1, 2] * fbz,
        R[2, 0] * fbx + R[2, 1] * fby + R[2, 2] * fbz,
        R[0, 0] * mbx + R[0, 1] * mby + R[0, 2] * mbz,
        R[1, 0] * mbx + R[1, 1] * mby + R[1, 2] * mbz,
        R[2, 0] * mbx + R[2, 1] * mby + R[2, 2] * mbz,
        near,
    )


_COUNTER_ORDER = ("cmd_accepted", "cmd_rejected", "cmd_clamped", "failsafe_entries", "collisions", "arms",
                  "disarms", "crash_disarms")
_CONTACT_KINDS = ("floor", "wall", "box", "cylinder", "static")
_MAX_CONTACTS = 4  # open contacts a state keeps (more at once never happens: the vehicle is small)
STATE_SIZE = 50 + 3 * _MAX_CONTACTS  # float64 values of Simulation.export_state
_ZERO_CMD = (0.0, 0.0, 0.0, 0.0, 0.0)
_REST_SPEED = 1e-3  # m/s and rad/s: below this, disarmed on the floor, the vehicle is parked (not stepped)
_WORLD_FRAME = pb.WORLD_FRAME


def _start_pose(world, params: SimParams, start_pose: tuple[float, float, float] | None,
                start: int) -> tuple[float, float, float]:
    """(x, y, yaw) in m, m, rad: `start_pose` if given, else params.start_pose if set, else world.starts[start]."""
    if start_pose is None and len(params.start_pose) == 3:
        start_pose = tuple(params.start_pose)
    if start_pose is None:
        starts = tuple(getattr(world, "starts", ()))
        if not 0 <= start < len(starts):
            raise ValueError(
                f"start: index {start} but the world '{getattr(world, 'name', '?')}' has "
                f"{len(starts)} start pose(s)"
            )
        s = starts[start]
        start_pose = (float(s.x), float(s.y), float(s.yaw))
    return tuple(float(v) for v in start_pose)


class Simulation:
    """One simulated vehicle in one world. Drive it with arm(), set_command() and step()/step_until()."""

    def __init__(
        self,
        world,
        params: SimParams | None = None,
        seed: int = 0,
        start_pose: tuple[float, float, float] | None = None,
        vehicle: VehicleConstants = HECTOR,
        start: int = 0,
    ):
        """world: a common.world.World (walls, boxes, cylinders, starts; static_boxes()/static_cylinders()
        are used when present). start_pose: (x, y, yaw) in m, m, rad; default params.start_pose, else
        world.starts[start] (the stack's `stack.start`).
        The vehicle starts disarmed, resting on the floor."""
        self.params = params or SimParams()
        self.params.validate()
        self.vc = vehicle
        self.world = world
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        p = self.params
        self.dt = 1.0 / p.physics_hz
        self._hz = float(p.physics_hz)
        self.truth_period = 1.0 / p.truth_hz
        self._lag = motor_lag_gain(vehicle, self.dt)
        self.start_pose = _start_pose(world, p, start_pose, start)
        self._connect()
        self._pack_kernel_arrays()
        self._init_state()

    # ---- construction ----------------------------------------------------------------------------------

    def _connect(self) -> None:
        """A pybullet DIRECT client of our own, with the world and the vehicle in it."""
        self._cid = -1
        self._cid = pb.connect(pb.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet: cannot open a DIRECT client")
        try:
            self._build()
        except Exception:
            pb.disconnect(physicsClientId=self._cid)
            self._cid = -1  # never disconnect it again: pybullet reuses client ids
            raise

    def _pack_kernel_arrays(self) -> None:
        """Packed parameters and state for the compiled step (layouts _P_*, _S_*)."""
        p, vehicle = self.params, self.vc
        reach = math.sqrt(sum(h * h for h in vehicle.collision_half_extents))  # bounding-sphere radius
        margin = _CONTACT_MARGIN + 0.5 * math.sqrt(2.0) * _CLEARANCE_RES  # + half a cell diagonal
        spec = self._clear_spec
        head = [
            self.dt,
            self._lag,
            *(float(e) for e in p.wind),
            spec.origin_x,
            spec.origin_y,
            1.0 / spec.resolution,
            0.0,
            0.0,
            reach + margin,
            reach + _CONTACT_MARGIN,
        ]
        assert len(head) == _P_GAINS
        self._P = np.concatenate([np.array(head), pack_gains(p.gains), vehicle.packed()])
        self._S = np.zeros(15)
        self._integ = self._S[_S_INTEG:_S_SP]  # controller integrators (see controller.cascaded_pid)
        self._sp = self._S[_S_SP:_S_MOTORS]  # controller setpoints: roll_d, pitch_d, p_d, q_d, r_d
        self._motors = self._S[_S_MOTORS:]  # rotor thrusts, N
        self._Rm = np.eye(3)

    def _init_state(self) -> None:
        """Disarmed, at rest where _build put the vehicle, no command yet (in failsafe), counters at zero."""
        p = self.params
        self.tracker = ContactTracker(p.separation_time, p.landing_speed)
        self._steps = 0
        self._armed = False
        self._cmd = _ZERO_CMD
        self._cmd_time = -math.inf  # sim time of the last accepted command
        self._in_failsafe = True
        self._parked = False
        self._can_park = p.gust_std == 0.0 and not any(p.wind)  # gusts or wind could move a resting vehicle
        self._events: list[CollisionEvent] = []
        self._counters: dict[str, int] = {
            "cmd_accepted": 0,
            "cmd_rejected": 0,
            "cmd_clamped": 0,
            "failsafe_entries": 0,
            "collisions": 0,
            "arms": 0,
            "disarms": 0,
            "crash_disarms": 0,
            "motor_failures": 0,
        }
        self._motor_failure_step = (round(p.motor_failure_at * p.physics_hz) if p.motor_failure_at >= 0.0
                                    else -1)
        self._motors_failed = False
        self._crash_cos = math.cos(p.crash_tilt) if p.crash_tilt > 0.0 else -2.0
        self._crash_steps = max(1, round(p.crash_time * p.physics_hz))
        self._flipped_steps = 0
        self._pos, self._q = pb.getBasePositionAndOrientation(self._body, physicsClientId=self._cid)
        self._vel, self._w_world = pb.getBaseVelocity(self._body, physicsClientId=self._cid)
        self._vel_prev = self._vel
        self._timeout = p.cmd_timeout + 1e-9
        self._gust_std = p.gust_std

    def _build(self) -> None:
        c = self._cid
        p = self.params
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSubSteps=0,
            numSolverIterations=p.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        floor = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self._floor = pb.createMultiBody(0.0, floor, physicsClientId=c)
        self._build_static_world()
        self._build_vehicle()

    def _build_static_world(self) -> None:
        """Every wall, box and cylinder as one static compound body, and the clearance map of them."""
        c = self._cid
        # the solids, for naming contacts: (name, kind, centre, half extents | (radius, half height), yaw)
        self._solids: list[tuple[str, str, tuple, tuple, float]] = []
        if hasattr(self.world, "static_boxes"):
            boxes = list(self.world.static_boxes())
            cyls = list(self.world.static_cylinders())
        else:  # a bare world object: build the same primitives (walls lengthened by thickness/2 at each end)
            boxes, cyls = _primitives(self.world)
        n_walls = len(getattr(self.world, "walls", ()))
        types, half, radii, lengths, pos, orn = [], [], [], [], [], []
        for i, (centre, he, yaw) in enumerate(boxes):
            name = f"wall {i}" if i < n_walls else f"box {i - n_walls}"
            self._solids.append((name, "box", tuple(centre), tuple(he), float(yaw)))
            types.append(pb.GEOM_BOX)
            half.append(list(he))
            radii.append(0.0)
            lengths.append(0.0)
            pos.append(list(centre))
            orn.append(list(pb.getQuaternionFromEuler((0.0, 0.0, yaw))))
        for k, (centre, radius, height) in enumerate(cyls):
            self._solids.append((f"cylinder {k}", "cylinder", tuple(centre), (radius, 0.5 * height), 0.0))
            types.append(pb.GEOM_CYLINDER)
            half.append([0.0, 0.0, 0.0])
            radii.append(float(radius))
            lengths.append(float(height))
            pos.append(list(centre))
            orn.append([0.0, 0.0, 0.0, 1.0])
        self._clear_spec, self._clearance = _clearance_map(self._solids, _CLEARANCE_RES)
        self._solid_names = [sd[0] for sd in self._solids]
        # (n, 8): kind (0 box, 1 cylinder), centre xyz, half sizes (box: x, y, z; cylinder: r, h/2, -), yaw
        self._solid_geom = np.array(
            [
                [0.0 if k == "box" else 1.0, *c, *(tuple(sz) + (0.0,) * (3 - len(sz))), yaw]
                for _, k, c, sz, yaw in self._solids
            ],
            dtype=np.float64,
        ).reshape(-1, 8)
        self._static = -1
        if types:
            shape = pb.createCollisionShapeArray(
                types,
                radii=radii,
                halfExtents=half,
                lengths=lengths,
                collisionFramePositions=pos,
                collisionFrameOrientations=orn,
                physicsClientId=c,
            )
            self._static = pb.createMultiBody(0.0, shape, physicsClientId=c)

    def _build_vehicle(self) -> None:
        """The vehicle's rigid body, resting on the floor at the start pose."""
        c = self._cid
        vc = self.vc
        body = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=list(vc.collision_half_extents), physicsClientId=c
        )
        x, y, yaw = self.start_pose
        self._body = pb.createMultiBody(
            vc.mass,
            body,
            basePosition=(x, y, vc.collision_half_extents[2]),
            baseOrientation=pb.getQuaternionFromEuler((0.0, 0.0, yaw)),
            physicsClientId=c,
        )
        # our inertia, no pybullet damping (drag is eq. 3.33-3.34), no bounce
        pb.changeDynamics(
            self._body,
            -1,
            localInertiaDiagonal=list(vc.inertia),
            linearDamping=0.0,
            angularDamping=0.0,
            restitution=0.0,
            lateralFriction=0.6,
            physicsClientId=c,
        )

    # ---- state -----------------------------------------------------------------------------------------

    def _w_body(self) -> tuple[float, float, float]:
        r = _quat_to_rows(self._q)
        w = self._w_world
        return (
            r[0] * w[0] + r[3] * w[1] + r[6] * w[2],
            r[1] * w[0] + r[4] * w[1] + r[7] * w[2],
            r[2] * w[0] + r[5] * w[1] + r[8] * w[2],
        )

    @property
    def time(self) -> float:
        """Sim time (s): steps / physics_hz."""
        return self._steps / self.params.physics_hz

    @property
    def counters(self) -> dict[str, int]:
        """Counts: steps, cmd_accepted, cmd_rejected (NaN/inf), cmd_clamped (over-limit, still accepted),
        failsafe_entries, collisions, arms, disarms (including) crash_disarms (flipped: motors cut)."""
        return {"steps": self._steps, **self._counters}

    @property
    def steps(self) -> int:
        """Physics steps taken."""
        return self._steps

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def failsafe(self) -> bool:
        """True while no command is in force (none accepted within cmd_timeout): zero velocity is held."""
        return self._in_failsafe

    @property
    def motor_thrusts(self) -> tuple[float, float, float, float]:
        """The four rotors' current thrust (N)."""
        return tuple(float(f) for f in self._motors)

    @property
    def attitude_setpoint(self) -> tuple[float, float]:
        """(roll_d, pitch_d) rad, the controller's last attitude setpoint."""
        return float(self._sp[0]), float(self._sp[1])

    def truth(self) -> Truth:
        """Ground truth now (after the last step)."""
        v, v0, k = self._vel, self._vel_prev, self._hz
        acc = ((v[0] - v0[0]) * k, (v[1] - v0[1]) * k, (v[2] - v0[2]) * k)
        return Truth(self._steps / self._hz, self._pos, self._q, v, acc, self._w_body(), self._armed)

    # ---- inputs ----------------------------------------------------------------------------------------

    def arm(self, armed: bool) -> None:
        """Motors on (True) or off (False). Disarming in flight cuts the rotors (the vehicle falls). After a motor
        failure (SimParams.motor_failure_at) arming is ignored."""
        armed = bool(armed) and not self._motors_failed
        if armed != self._armed:
            self._counters["arms" if armed else "disarms"] += 1
            self._flipped_steps = 0
            self._integ[:] = 0.0
            self._sp[:] = 0.0
        self._armed = armed

    def set_command(self, vx: float, vy: float, vz: float, yaw_rate: float, frame: str = "body") -> bool:
        """A velocity command (hector's cmd_vel): vx, vy (m/s) in the heading frame (x along the nose
        projected on the horizontal plane, y left), vz (m/s) up, yaw_rate (rad/s) counter-clockwise.
        frame "body" (the default; VelocityCommand's header.frame) is that heading frame; "world" takes vx,
        vy in the world frame (ENU), turned into the heading frame at each step's yaw. Another frame is
        rejected.

        A command with a NaN or infinite value is rejected (returns False, counted in 'cmd_rejected'; the
        previous command stays in force and the failsafe timer keeps running). An over-limit command is
        clamped (horizontal speed to max_vxy keeping its direction, vz to max_vz, yaw_rate to max_yaw_rate),
        counted in 'cmd_clamped' and accepted. Returns True when accepted.
        """
        if frame not in ("body", "world"):
            self._counters["cmd_rejected"] += 1
            return False
        try:
            v = [float(vx), float(vy), float(vz), float(yaw_rate)]
        except (TypeError, ValueError):
            self._counters["cmd_rejected"] += 1
            return False
        if not all(math.isfinite(e) for e in v):
            self._counters["cmd_rejected"] += 1
            return False
        p = self.params
        clamped = False
        h = math.hypot(v[0], v[1])
        if h > p.max_vxy:
            v[0], v[1] = v[0] * p.max_vxy / h, v[1] * p.max_vxy / h
            clamped = True
        if abs(v[2]) > p.max_vz:
            v[2] = math.copysign(p.max_vz, v[2])
            clamped = True
        if abs(v[3]) > p.max_yaw_rate:
            v[3] = math.copysign(p.max_yaw_rate, v[3])
            clamped = True
        if clamped:
            self._counters["cmd_clamped"] += 1
        self._counters["cmd_accepted"] += 1
        self._cmd = (v[0], v[1], v[2], v[3], 1.0 if frame == "world" else 0.0)
        self._cmd_time = self._steps * self.dt
        self._in_failsafe = False
        return True

    # ---- stepping --------------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance one physics step (1 / physics_hz s)."""
        if self._steps == self._motor_failure_step:  # fault injection: the rotors fail, the vehicle falls
            self.arm(False)
            self._motors_failed = True
            self._motors[:] = 0.0
            self._counters["motor_failures"] += 1
        if self._parked:
            if not self._armed:
                # at rest on the floor, rotors off: nothing can move, the state stays exactly as it is
                self._steps += 1
                self._vel_prev = self._vel
                return
            self._parked = False
        c = self._cid
        # 1. command in force, failsafe
        if not self._in_failsafe and self._steps * self.dt - self._cmd_time > self._timeout:
            self._in_failsafe = True
            self._counters["failsafe_entries"] += 1
        cmd = _ZERO_CMD if self._in_failsafe else self._cmd

        # 2-4. controller, mixer, rotor lag, wrench (compiled)
        fx, fy, fz, mx, my, mz, near = _step_kernel(
            self._armed,
            cmd,
            self._pos,
            self._q,
            self._vel,
            self._w_world,
            self._vel_prev,
            self._P,
            self._S,
            self._Rm,
            self._clearance,
        )
        if self._gust_std > 0.0:
            g = self._rng.normal(0.0, self._gust_std, 3)
            fx, fy, fz = fx + float(g[0]), fy + float(g[1]), fz + float(g[2])
        # (pybullet calls take positional arguments here: keywords cost ~0.3 µs a call, 5 calls a step)
        body = self._body
        pb.applyExternalForce(body, -1, (fx, fy, fz), self._pos, _WORLD_FRAME, c)
        pb.applyExternalTorque(body, -1, (mx, my, mz), _WORLD_FRAME, c)

        # 5. integrate
        pb.stepSimulation(c)
        self._steps += 1

        # 6. new state (the acceleration is (v - v_prev) / dt, formed where it is used)
        self._vel_prev = v_before = self._vel
        self._pos, self._q = pb.getBasePositionAndOrientation(body, c)
        self._vel, self._w_world = pb.getBaseVelocity(body, c)
        if self._armed and self._crash_cos > -1.0:
            qx, qy = self._q[0], self._q[1]
            if 1.0 - 2.0 * (qx * qx + qy * qy) < self._crash_cos:  # R[2, 2] = cos(tilt)
                self._flipped_steps += 1
                if self._flipped_steps >= self._crash_steps:
                    self.arm(False)  # flipped: cut the motors, as an autopilot's crash detector does
                    self._counters["crash_disarms"] += 1
            else:
                self._flipped_steps = 0

        # 7. contacts (bodyA, bodyB = any, linkA = any, linkB = any)
        contacts = pb.getContactPoints(body, -1, -2, -2, c) if near else ()
        if contacts or self.tracker.in_contact:
            touching: dict[str, tuple[float, float, float]] = {}
            for cp in contacts:
                if cp[8] > 0.0:  # positive distance: near, not touching
                    continue
                name = "floor" if cp[2] == self._floor else self._name_solid(cp[6])
                if name not in touching:
                    touching[name] = cp[6]
            new = self.tracker.update(self.time, touching, self._pos, v_before)
            if new:
                self._events.extend(new)
                self._counters["collisions"] += len(new)
            if touching and self._armed:
                # touching the floor or a solid, the rates and the horizontal velocity cannot follow their
                # setpoints: hold those integrators at zero (as autopilots do while landed), so no wind-up
                # kicks the take-off or the moment the vehicle comes free
                self._integ[0] = self._integ[1] = 0.0
                self._integ[3] = self._integ[4] = self._integ[5] = 0.0
            elif "floor" in touching and self._can_park:
                self._park_if_at_rest()

    def _park_if_at_rest(self) -> None:
        """Disarmed, rotors stopped, on the floor and still: stop stepping pybullet until armed. Exact (a body
        at rest under gravity on a plane stays at rest) and it makes idling before take-off nearly free."""
        v, w = self._vel, self._w_world
        if (
            max(self._motors) < 1e-9
            and v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < _REST_SPEED**2
            and w[0] * w[0] + w[1] * w[1] + w[2] * w[2] < _REST_SPEED**2
        ):
            self._parked = True
            self._vel_prev = self._vel

    # ---- the state as numbers (a restarted sim resumes from it) ------------------------------------------

    def export_state(self) -> np.ndarray:
        """Everything that decides the next steps, as float64 (STATE_SIZE): step count, pose, velocities,
        controller integrators and setpoints, rotor thrusts, the command in force and its time, failsafe,
        armed, parked, the crash detector and the open contacts. `restore_state` puts it back."""
        out = np.zeros(STATE_SIZE)
        out[0] = self._steps
        out[1:4], out[4:8] = self._pos, self._q
        out[8:11], out[11:14], out[14:17] = self._vel, self._w_world, self._vel_prev
        out[17:32] = self._S
        out[32:37] = self._cmd
        out[37] = self._cmd_time if math.isfinite(self._cmd_time) else -1.0e300
        out[38:42] = self._in_failsafe, self._armed, self._parked, self._flipped_steps
        out[42:50] = [self._counters[k] for k in _COUNTER_ORDER]
        contacts = sorted(self.tracker._last_seen.items())[:_MAX_CONTACTS]
        for i, (name, t) in enumerate(contacts):
            kind, _, idx = name.partition(" ")
            out[50 + 3 * i: 53 + 3 * i] = _CONTACT_KINDS.index(kind) + 1, float(idx or 0), t
        return out

    def restore_state(self, state: np.ndarray) -> None:
        """Put back a state from `export_state` (of a Simulation of the same world and params): the vehicle is
        where it was, moving as it was, its autopilot and rotors as they were, and time goes on from there."""
        a = np.asarray(state, float)
        if a.shape != (STATE_SIZE,) or not np.all(np.isfinite(a[:37])):
            raise ValueError(f"sim state: expected {STATE_SIZE} finite values, got shape {a.shape}")
        c = self._cid
        self._steps = int(a[0])
        self._pos, self._q = tuple(map(float, a[1:4])), tuple(map(float, a[4:8]))
        self._vel, self._w_world = tuple(map(float, a[8:11])), tuple(map(float, a[11:14]))
        self._vel_prev = tuple(map(float, a[14:17]))
        pb.resetBasePositionAndOrientation(self._body, self._pos, self._q, physicsClientId=c)
        pb.resetBaseVelocity(self._body, self._vel, self._w_world, physicsClientId=c)
        self._S[:] = a[17:32]
        self._cmd = tuple(map(float, a[32:37]))
        self._cmd_time = -math.inf if a[37] <= -1.0e299 else float(a[37])
        self._in_failsafe, self._armed, self._parked = bool(a[38]), bool(a[39]), bool(a[40])
        self._flipped_steps = int(a[41])
        for k, v in zip(_COUNTER_ORDER, a[42:50], strict=True):
            self._counters[k] = int(v)
        self.tracker._last_seen = {}
        for i in range(_MAX_CONTACTS):
            kind, idx, t = a[50 + 3 * i: 53 + 3 * i]
            if kind > 0:
                name = _CONTACT_KINDS[int(kind) - 1]
                self.tracker._last_seen[name if name in ("floor", "static") else f"{name} {int(idx)}"] = float(t)
        # a gust stream of its own from here (the uninterrupted run's is gone with the process)
        self._rng = np.random.default_rng([self.seed, self._steps])

    def step_until(self, t: float) -> int:
        """Step until sim time >= t (s); returns the number of steps taken."""
        n = 0
        # compare in steps, not floats: the step whose end time is >= t - half a step
        target = math.ceil(t * self.params.physics_hz - 1e-6)
        while self._steps < target:
            self.step()
            n += 1
        return n

    def pop_collisions(self) -> list[CollisionEvent]:
        """Collision events since the last call, oldest first."""
        ev, self._events = self._events, []
        return ev

    # ---- helpers ---------------------------------------------------------------------------------------

    def _name_solid(self, point: tuple[float, float, float]) -> str:
        """The solid nearest to a contact point (the one it lies on)."""
        k = _nearest_solid(self._solid_geom, point[0], point[1], point[2])
        return self._solid_names[k] if k >= 0 else "static"

    def close(self) -> None:
        """Release the pybullet client."""
        if self._cid >= 0:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._cid)
            self._cid = -1

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):
            self.close()


def _primitives(world) -> tuple[list, list]:
    """(boxes, cylinders) as World.static_boxes()/static_cylinders() return them, from a world's fields."""
    boxes = []
    for w in getattr(world, "walls", ()):
        length = math.hypot(w.x1 - w.x0, w.y1 - w.y0)
        boxes.append(
            (
                ((w.x0 + w.x1) / 2, (w.y0 + w.y1) / 2, w.height / 2),
                ((length + w.thickness) / 2, w.thickness / 2, w.height / 2),
                math.atan2(w.y1 - w.y0, w.x1 - w.x0),
            )
        )
    for b in getattr(world, "boxes", ()):
        boxes.append(((b.x, b.y, b.z + b.height / 2), (b.size_x / 2, b.size_y / 2, b.height / 2), b.yaw))
    cyls = [((c.x, c.y, c.z + c.height / 2), c.radius, c.height) for c in getattr(world, "cylinders", ())]
    return boxes, cyls


def _clearance_map(solids, resolution: float) -> tuple[GridSpec, np.ndarray]:
    """(spec, dist): the horizontal distance (m) from each cell centre to the nearest solid's footprint (0
    inside one), over the solids' extent grown by 1 m; outside that grid every solid is > 1 m away. Heights
    are ignored, which is conservative: it only makes the contact query run more often."""
    if not solids:
        return GridSpec(0.0, 0.0, resolution, 1, 1), np.full((1, 1), np.inf)
    ext = []
    for _, kind, c, size, _yaw in solids:
        r = math.hypot(size[0], size[1]) if kind == "box" else size[0]
        ext.append((c[0] - r, c[1] - r, c[0] + r, c[1] + r))
    e = np.array(ext)
    xmin, ymin, xmax, ymax = e[:, 0].min(), e[:, 1].min(), e[:, 2].max(), e[:, 3].max()
    spec = GridSpec.covering(xmin, ymin, xmax, ymax, resolution, margin=1.0)
    xs, ys = spec.cell_to_world(np.arange(spec.width), np.arange(spec.height))
    px, py = np.meshgrid(xs, ys)
    d = np.full(spec.shape, np.inf)
    for _, kind, c, size, yaw in solids:
        dx, dy = px - c[0], py - c[1]
        if kind == "box":
            cy, sy = math.cos(yaw), math.sin(yaw)
            u = np.maximum(np.abs(dx * cy + dy * sy) - size[0], 0.0)
            v = np.maximum(np.abs(-dx * sy + dy * cy) - size[1], 0.0)
            np.minimum(d, np.hypot(u, v), out=d)
        else:
            np.minimum(d, np.maximum(np.hypot(dx, dy) - size[0], 0.0), out=d)
    return spec, d


@numba.njit(cache=True)
def _nearest_solid(geom, px, py, pz):
    """Index of the solid (rows of Simulation._solid_geom) nearest to a point, -1 when there is none."""
    best, best_d = -1, np.inf
    for i in range(geom.shape[0]):
        dx, dy, dz = px - geom[i, 1], py - geom[i, 2], pz - geom[i, 3]
        if geom[i, 0] == 0.0:  # box: distance to the rotated box
            c, s = math.cos(geom[i, 7]), math.sin(geom[i, 7])
            u = max(abs(c * dx + s * dy) - geom[i, 4], 0.0)
            w = max(abs(-s * dx + c * dy) - geom[i, 5], 0.0)
            h = max(abs(dz) - geom[i, 6], 0.0)
        else:  # vertical cylinder
            u = max(math.sqrt(dx * dx + dy * dy) - geom[i, 4], 0.0)
            w = 0.0
            h = max(abs(dz) - geom[i, 5], 0.0)
        d = u * u + w * w + h * h
        if d < best_d:
            best, best_d = i, d
    return best
