"""Benchmark: the simulator alone at rtf max, in sim seconds per wall second (must be >= 200).

    python benchmarks/sim.py [--map map2_obstacles] [--seconds 60] [--repeats 5]

Each scenario runs the Simulation as the service main will: a command every 50 ms of sim time (20 Hz, like
the flight controller) and truth() read every 5 ms (200 Hz, to feed the IMU). Reported: the median (and
best) over repeats of sim seconds per wall second, and the cost of one physics step; the rows run
interleaved in each repeat, so load from other processes falls on all alike. The `pybullet:` rows are the
floor: the pybullet calls a step makes (apply force, apply torque, step, read pose, read velocity; and read
contacts, which the sim makes only near a solid or the floor) in a bare loop, no controller, no Python.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np
import pybullet as pb

from quadscout.common.geometry import GRAVITY, quat_to_rpy
from quadscout.common.world import StartPose, Wall, World, load_world
from quadscout.services.sim.params import SimParams
from quadscout.services.sim.simulation import Simulation


def run(sim: Simulation, seconds: float, cmd_fn) -> float:
    """Wall seconds to advance `seconds` of sim time."""
    t_end = sim.time + seconds
    n_truth = round(0.05 / sim.truth_period)
    t0 = time.perf_counter()
    while sim.time < t_end - 1e-9:
        sim.set_command(*cmd_fn(sim.time))
        for _ in range(n_truth):
            sim.step_until(sim.time + sim.truth_period)
            sim.truth()
    return time.perf_counter() - t0


SCENARIOS = ("hover", "flying circles", "resting disarmed on the floor")


def scenario_once(world, params: SimParams, name: str, seconds: float) -> float:
    """sim s / wall s of one run."""
    with Simulation(world, params) as sim:
        if name == "resting disarmed on the floor":
            wall = run(sim, seconds, lambda t: (0.0, 0.0, 0.0, 0.0))
        else:
            sim.arm(True)
            run(sim, 3.0, lambda t: (0.0, 0.0, 0.5, 0.0))  # take off to ~1.5 m
            if name == "hover":
                wall = run(sim, seconds, lambda t: (0.0, 0.0, 0.0, 0.0))
            else:  # 0.5 m circles (0.3 m/s, 0.6 rad/s): tilted, turning, all loops busy
                wall = run(sim, seconds, lambda t: (0.3, 0.0, 0.0, 0.6))
    return seconds / wall


def pybullet_once(world, params: SimParams, seconds: float, contacts: bool) -> float:
    """sim s / wall s of the bare pybullet calls of a step (positional arguments, as the sim makes them)."""
    up = (0.0, 0.0, 14.5)
    zero = (0.0, 0.0, 0.0)
    wf = pb.WORLD_FRAME
    with Simulation(world, params) as sim:
        c, b = sim._cid, sim._body
        n = int(seconds * params.physics_hz)
        t0 = time.perf_counter()
        for _ in range(n):
            pb.applyExternalForce(b, -1, up, zero, wf, c)
            pb.applyExternalTorque(b, -1, zero, wf, c)
            pb.stepSimulation(c)
            pb.getBasePositionAndOrientation(b, c)
            pb.getBaseVelocity(b, c)
            if contacts:
                pb.getContactPoints(b, -1, -2, -2, c)
        return seconds / (time.perf_counter() - t0)


PB5, PB6 = "pybullet: 5 calls (no contacts)", "pybullet: 6 calls (+contacts)"


def measure(world, params: SimParams, seconds: float, repeats: int) -> dict[str, list[float]]:
    """Every row once per repeat, interleaved, so that load from other processes falls on all alike."""
    rows: dict[str, list[float]] = {n: [] for n in (*SCENARIOS, PB5, PB6)}
    for _ in range(repeats):
        for n in SCENARIOS:
            rows[n].append(scenario_once(world, params, n, seconds))
        rows[PB5].append(pybullet_once(world, params, seconds, False))
        rows[PB6].append(pybullet_once(world, params, seconds, True))
    return rows


def components(world, params: SimParams, n: int = 4000, repeats: int = 7) -> list[tuple[str, float, float]]:
    """Median and best cost (us) of the pieces of a hovering step, timed back to back in one process."""
    from quadscout.services.sim.simulation import _step_kernel

    with Simulation(world, params) as sim:
        sim.arm(True)
        run(sim, 3.0, lambda t: (0.0, 0.0, 0.5, 0.0))
        sim.set_command(0.0, 0.0, 0.0, 0.0)
        S = sim._S.copy()
        args = (
            True,
            (0.0, 0.0, 0.0, 0.0, 0.0),
            sim._pos,
            sim._q,
            sim._vel,
            sim._w_world,
            sim._vel_prev,
            sim._P,
            S,
            sim._Rm.copy(),
            sim._clearance,
        )
        res: dict[str, list[float]] = {
            "Simulation.step()": [],
            "  compiled controller+wrench": [],
            "Simulation.truth()": [],
            "Simulation.set_command()": [],
        }
        for _ in range(repeats):
            sim.set_command(0.0, 0.0, 0.0, 0.0)
            t = time.perf_counter()
            for _ in range(n):
                sim.step()
            res["Simulation.step()"].append((time.perf_counter() - t) / n * 1e6)
            t = time.perf_counter()
            for _ in range(n):
                _step_kernel(*args)
            res["  compiled controller+wrench"].append((time.perf_counter() - t) / n * 1e6)
            t = time.perf_counter()
            for _ in range(n):
                sim.truth()
            res["Simulation.truth()"].append((time.perf_counter() - t) / n * 1e6)
            t = time.perf_counter()
            for _ in range(n):
                sim.set_command(0.0, 0.0, 0.0, 0.0)
            res["Simulation.set_command()"].append((time.perf_counter() - t) / n * 1e6)
    return [(k, statistics.median(v), min(v)) for k, v in res.items()]


def responses() -> list[tuple[str, str]]:
    """The controller's step responses in an empty 40 m room (the numbers docs/sim.md quotes)."""
    h = 20.0
    walls = (Wall(-h, -h, h, -h), Wall(h, -h, h, h), Wall(h, h, -h, h), Wall(-h, h, -h, -h))
    world = World(
        "open", 4 * h * h, walls, (), (), (), (StartPose(-15.0, 0.0, 0.0),), (-h, -h, h, h), "<open>"
    )
    out = []
    with Simulation(world) as sim:

        def fly(cmd, duration):
            rec = []
            t_end = sim.time + duration
            while sim.time < t_end - 1e-9:
                sim.set_command(*cmd)
                for _ in range(10):
                    sim.step_until(sim.time + sim.truth_period)
                    rec.append(sim.truth())
            return rec, np.array([t.stamp for t in rec]) - rec[0].stamp + sim.truth_period

        sim.arm(True)
        rec, st = fly((0.0, 0.0, 0.5, 0.0), 2.0)
        vz = np.array([t.velocity[2] for t in rec])
        out.append(
            (
                "vz 0 -> 0.5 m/s",
                f"90 % in {st[np.argmax(vz > 0.45)]:.2f} s; z {rec[-1].position[2]:.2f} m after 2 s",
            )
        )
        rec, st = fly((0.0, 0.0, 0.0, 0.0), 12.0)
        z = np.array([t.position[2] for t in rec])
        xy = np.array([t.position[:2] for t in rec[400:]])
        out.append(("vz 0.5 -> 0 m/s", f"altitude rises {z.max() - z[0]:.3f} m more, then holds"))
        out.append(
            (
                "hover, zero command, last 10 s",
                f"altitude range {np.ptp(z[400:]) * 100:.1f} cm, xy drift "
                f"{np.max(np.linalg.norm(xy - xy[0], axis=1)) * 1000:.1f} mm",
            )
        )
        rec, st = fly((1.0, 0.0, 0.0, 0.0), 10.0)
        vx = np.array([t.velocity[0] for t in rec])
        pitch = np.array([quat_to_rpy(t.orientation)[1] for t in rec])
        expected = math.atan(sim.vc.drag_force[0] / (sim.vc.mass * GRAVITY))
        out.append(
            (
                "vx 0 -> 1 m/s",
                f"90 % in {st[np.argmax(vx > 0.9)]:.2f} s, overshoot "
                f"{max(vx.max() - 1.0, 0.0) * 100:.1f} %, peak pitch {pitch.max():.3f} rad, "
                f"steady pitch {pitch[-200:].mean():.5f} rad (atan(C_wx v^2 / m g) = "
                f"{expected:.5f}), vx {vx[-200:].mean():.3f} m/s after 10 s",
            )
        )
        fly((0.0, 0.0, 0.0, 0.0), 5.0)
        rec, st = fly((0.0, 0.0, 0.0, 0.5), 4.0)
        wz = np.array([t.angular_rate[2] for t in rec])
        out.append(
            (
                "yaw rate 0 -> 0.5 rad/s",
                f"90 % in {st[np.argmax(wz > 0.45)]:.2f} s, steady {wz[-200:].mean():.4f} rad/s",
            )
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="map2_obstacles")
    ap.add_argument("--seconds", type=float, default=60.0, help="sim seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--physics-hz", type=float, default=SimParams().physics_hz)
    ap.add_argument("--start", type=int, default=1, help="start pose (map2: 1 is in open space)")
    a = ap.parse_args()
    world = load_world(a.map)
    p = SimParams(physics_hz=a.physics_hz)
    with Simulation(world, p, start=a.start) as sim:  # compile (numba cache) and warm up outside the timings
        sim.arm(True)
        run(sim, 1.0, lambda t: (0.0, 0.0, 0.5, 0.0))
    load0 = os.getloadavg()[0]
    rows = measure(world, p, a.seconds, a.repeats)
    load1 = os.getloadavg()[0]
    n_solids = len(world.walls) + len(world.boxes) + len(world.cylinders)
    print(
        f"sim alone, rtf max: map {a.map} ({n_solids} solids), physics {p.physics_hz:g} Hz, truth "
        f"{p.truth_hz:g} Hz, {a.seconds:g} sim s x {a.repeats}; load average {load0:.1f} -> {load1:.1f} "
        f"on {os.cpu_count()} cores"
    )
    print(
        f"{'scenario':32s} {'sim s/wall s (median)':>22s} {'best':>6s} {'us/step (median)':>17s} "
        f"{'>= 200x':>8s}"
    )
    for name, rtfs in rows.items():
        med = statistics.median(rtfs)
        ok = "" if name.startswith("pybullet") else ("yes" if med >= 200 else "NO")
        print(f"{name:32s} {med:22.0f} {max(rtfs):6.0f} {1e6 / (med * p.physics_hz):17.2f} {ok:>8s}")
    print()
    print(f"{'cost of one call (hovering)':32s} {'median us':>10s} {'best us':>8s}")
    for name, med, best in components(world, p):
        print(f"{name:32s} {med:10.2f} {best:8.2f}")
    print()
    print("controller step responses (default gains, truth at 200 Hz)")
    for name, text in responses():
        print(f"{name:32s} {text}")


if __name__ == "__main__":
    main()
