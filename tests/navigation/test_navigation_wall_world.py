"""Hand-made LIDAR scans for the reactive-navigation tests (no tests here; imported by them)."""

import numpy as np

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))  # 1081 beams, 270°, angle_min −135°


def scan_of(walls, pose=(0.0, 0.0, 0.0), rmax=30.0):
    """Ranges from pose to line segments ((x1, y1), (x2, y2)) in the world: a hand-made LIDAR."""
    x, y, yaw = pose
    seg = np.asarray(walls, dtype=float).reshape(-1, 4)
    if seg.size == 0:
        return np.full(ANGLES.shape, np.inf)
    a = ANGLES + yaw
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
    x1, y1 = seg[:, 0][None, :], seg[:, 1][None, :]
    ex, ey = (seg[:, 2] - seg[:, 0])[None, :], (seg[:, 3] - seg[:, 1])[None, :]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((x1 - x) * ey - (y1 - y) * ex) / den
        u = ((x1 - x) * dy - (y1 - y) * dx) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    r = np.where(hit, t, np.inf).min(axis=1)
    return np.where(r > rmax, np.inf, r)


def polygon(*pts):
    """Closed polygon as wall segments."""
    return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]


def clearance(walls, x, y):
    """Distance (m) from (x, y) to the nearest wall segment."""
    best = np.inf
    for (x1, y1), (x2, y2) in walls:
        ex, ey = x2 - x1, y2 - y1
        t = np.clip(((x - x1) * ex + (y - y1) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        best = min(best, float(np.hypot(x - (x1 + t * ex), y - (y1 + t * ey))))
    return best


def fly_reactive(nav, walls, start, t_max, dt=0.025, nav_every=2, noise=0.0, seed=0):
    """Closed loop: hand-made LIDAR + FlightController + point mass + a reactive navigator (wall / opening).

    Returns (trajectory (N, 3) of x, y, t; the last nav status; min clearance to the walls in flight).
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "flight"))
    from pointmass import PointMass

    from quadscout.common import protocol as fi
    from quadscout.common.protocol import MissionOrder
    from quadscout.services.flight.controller import FlightController

    rng = np.random.default_rng(seed)
    fc = FlightController()
    veh = PointMass(x=start[0], y=start[1], z=0.0, yaw=start[2])
    fc.on_mission_command(MissionOrder("takeoff", 1))
    t, k = 0.0, 0
    traj, status, min_clear, req = [], None, np.inf, None
    while t < t_max:
        pose = (float(veh.pos[0]), float(veh.pos[1]), float(veh.yaw))
        scan = scan_of(walls, pose)
        if noise > 0:
            scan = scan + rng.normal(0.0, noise, scan.shape)
        fc.on_pose(t, *veh.pos, veh.yaw)
        fc.on_scan(scan, ANGLES, stamp=t, range_max=30.0)
        if fc.state == fi.HOVERING and fc.mode == fi.MODE_MISSION:
            fc.on_mission_command(MissionOrder("navigate", 2))
        if fc.mode == fi.MODE_NAVIGATION and k % nav_every == 0:
            req, status = nav.step(t, pose, scan, ANGLES, 0.1, 30.0)
            if req is not None:
                fc.on_velocity(req, t)
            if status.done:
                break
        cmd, arm, _ = fc.step(t)
        veh.step(cmd, arm, dt)
        if veh.pos[2] > 0.2:
            min_clear = min(min_clear, clearance(walls, veh.pos[0], veh.pos[1]))
        traj.append((veh.pos[0], veh.pos[1], t))
        t += dt
        k += 1
    return np.array(traj), status, min_clear


def world_segments(name, z=1.0, cylinder_sides=16):
    """The solids of a world file (maps/<name>.toml) cut at height z, as wall segments (ground truth: tests only)."""
    from quadscout.common.world import load_world

    w = load_world(name)
    boxes, cylinders = w._solids_at(z)
    segs = []
    for b in boxes:
        c = b.corners()
        segs += [(tuple(c[i]), tuple(c[(i + 1) % 4])) for i in range(4)]
    for cy in cylinders:
        t = np.linspace(0.0, 2 * np.pi, cylinder_sides + 1)
        px, py = cy.x + cy.radius * np.cos(t), cy.y + cy.radius * np.sin(t)
        segs += [((px[i], py[i]), (px[i + 1], py[i + 1])) for i in range(cylinder_sides)]
    return segs, w
