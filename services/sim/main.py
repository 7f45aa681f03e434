"""The sim service: owns sim time; steps the vehicle as far as the stack's progress allows.

Reads cmd/vel and cmd/arm (from flight; a feedback edge, so a command stamped t acts at t + lockstep_delay).
Writes sim/truth at truth_hz (in batches, one per progress report), sim/clock (with each progress report in
lockstep, else at clock_hz), sim/collision per contact, and its progress.

Lockstep: the sim takes the progress reports of the producers of its inputs (flight) and of every service
with an allowed lag in `stack.lag` (metrics), and never runs further ahead of one than that lag (default
`stack.lockstep_delay`). Every other service is held to the sim through those: its outputs reach flight
(sensors, estimator, navigation directly; mapper and mission through their feedback edges),
so its progress already bounds flight's. Those it only watches: it waits while one that was up is gone
(a restart). Taking all seven services' reports cost the sim 280 messages per sim second, and the stack
2.7x -> 3.3x real time (docs/benchmarks.md). A service that makes no progress for `stack.stall_timeout`
wall seconds is named; with `stack.on_stall = "go_on"` the sim then goes on without it.
`stack.rtf` paces sim time against wall time (`max`: as fast as the stack allows).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import service_state_dir
from quadscout.common.node import Node, run_service
from quadscout.common.world import load_world
from quadscout.services.sim.simulation import STATE_SIZE, Simulation
from quadscout.services.sim.snapshot import SimSnapshot

log = logging.getLogger("quadscout.sim")
SUBSCRIBED_TIMEOUT = 5.0  # s of wall time: after every consumer is alive, for Zenoh to route to it


class SimService:
    def __init__(self, node: Node) -> None:
        st = node.cfg.stack
        self.node = node
        self.params = node.cfg.service("sim")
        self.world = load_world(st.map)
        self.sim = Simulation(self.world, self.params, seed=st.seed, start=st.start)
        self.collisions = 0
        node.subscribe(K.CMD_VEL, self.on_cmd_vel)
        node.subscribe(K.CMD_ARM, self.on_cmd_arm)
        self.inputs_from = {node.producer_of(t) for t in (K.CMD_VEL, K.CMD_ARM)}
        # the state of every truth sample published, for a restart to go on from (snapshot.py)
        self.snapshot = SimSnapshot(service_state_dir(node.cfg, "sim") / "sim.state", STATE_SIZE + 1)
        self.resumed = self._resume()

    def _resume(self) -> bool:
        """A restart (Node.is_restart) goes on from the state of the last truth sample published: the vehicle
        where it was, moving as it was, and the clock goes on. A first start forgets any state in the folder."""
        state = self.snapshot.read() if self.node.is_restart() else None
        if state is None:
            self.snapshot.clear()
            return False
        self.sim.restore_state(state[:STATE_SIZE])
        self.collisions = int(state[STATE_SIZE])
        self.node.counters["resumed"] = 1
        tr = self.sim.truth()
        log.warning("sim: resumed after a restart at t=%.3f: (%.2f, %.2f, %.2f), armed %s", tr.stamp, *tr.position,
                    tr.armed)
        return True

    def on_cmd_vel(self, msg: M.VelocityCommand) -> None:
        # a world-frame command is re-rotated into the heading frame at every physics step
        self.sim.set_command(msg.vx, msg.vy, msg.vz, msg.yaw_rate, frame=msg.header.frame)

    def on_cmd_arm(self, msg: M.ArmCommand) -> None:
        self.sim.arm(msg.arm)

    def publish_state(self) -> None:
        tr = self.sim.truth()
        node = self.node
        node.now = tr.stamp
        self.snapshot.write(np.append(self.sim.export_state(), self.collisions))
        # the sample is copied when published (Bus.publish): the sim's own arrays go on changing
        node.publish(K.SIM_TRUTH, M.Truth(node.header(), tr.position, tr.orientation, tr.velocity, tr.acceleration,
                                          tr.angular_rate, tr.armed))
        for ev in self.sim.pop_collisions():
            self.collisions += 1
            node.publish(K.SIM_COLLISION, M.Collision(node.header(stamp=ev.stamp), np.array(ev.position),
                                                      ev.other, float(ev.speed), self.collisions))
            # a floor contact may be a touch-down (metrics judges its speed): logged, not warned about
            (log.info if ev.other == "floor" else log.warning)(
                "contact #%d with %s at (%.2f, %.2f, %.2f), %.2f m/s", self.collisions, ev.other, *ev.position,
                ev.speed)

    def on_shutdown(self) -> None:
        self.sim.close()
        self.snapshot.close()


def loop(node: Node, svc: SimService) -> None:
    st = node.cfg.stack
    others = [s for s in st.services if s != "sim"]
    for name in others:
        if name in svc.inputs_from or name in st.lag:
            node.track(name, wait_when_dead=True)
        else:
            node.watch(name)
    missing = node.wait_alive(others, node.cfg.supervisor.start_timeout)
    if missing:
        log.warning("starting without %s (not alive)", ", ".join(missing))
    # alive is not yet routed to: the first truth would be lost to a consumer Zenoh has not matched yet
    takers = [t for t, who in ((K.SIM_TRUTH, set(K.TRUTH_READERS)), (K.SIM_CLOCK, set(others)))
              if who & (set(others) - set(missing))]
    unmatched = node.bus.wait_subscribed(takers, SUBSCRIBED_TIMEOUT)
    if unmatched:
        log.warning("starting with no subscriber routed to %s after %.0f s", ", ".join(unmatched),
                    SUBSCRIBED_TIMEOUT)
    sim, period = svc.sim, svc.sim.truth_period
    clock_every = max(1, round(svc.params.physics_hz / svc.params.clock_hz))  # in physics steps
    rtf = st.rtf_value()
    wall0, sim0 = time.monotonic(), sim.time
    rate_window = (time.monotonic(), sim.time)
    achieved = 0.0
    stalled: dict[str, float] = {}

    if not svc.resumed:  # a resumed sim's state at this time was published by its earlier run
        svc.publish_state()
    node.now = sim.time
    node.publish(K.SIM_CLOCK, M.Clock(node.header(), 0.0))
    node.report_progress(sim.time)
    while not node.stopped:
        node.pump()
        t_next = round((round(sim.time / period) + 1) * period, 9)
        if t_next > node.watermark() + 1e-9:
            name = node.waiting_on()
            if name:
                stalled.setdefault(name, time.monotonic())
                idle = time.monotonic() - stalled[name]
                if idle > st.stall_timeout:
                    why = "no progress" if name in node.alive() else "not up (or gone)"
                    log.warning("waiting for %s: %s for %.0f s at t=%.3f", name, why, idle, sim.time)
                    stalled[name] = time.monotonic()
                    if st.on_stall == "go_on":
                        log.warning("going on without %s", name)
                        node.untrack(name)
            node.wait(0.05)
            continue
        stalled.clear()
        if math.isfinite(rtf):
            due = wall0 + (t_next - sim0) / rtf
            ahead = due - time.monotonic()
            if ahead > 0:
                node.wait(min(ahead, 0.05))
                continue
        node.process_until(sim.time)
        prev = node.cpu.switch("work") if node.cpu else ""
        sim.step_until(t_next)
        svc.publish_state()
        if node.cpu:
            node.cpu.switch(prev)
        now = time.monotonic()
        if now - rate_window[0] >= 1.0:
            achieved = (sim.time - rate_window[1]) / (now - rate_window[0])
            rate_window = (now, sim.time)
            node.counters["real_time_factor"] = round(achieved, 2)
            node.counters.update(sim.counters)
        # In lockstep the clock goes out with each progress report (every stack.sync_period): nothing in the
        # stack times itself by it then, and the tools that show it need no more. Without, at clock_hz.
        if node.report_progress(sim.time) if st.lockstep else sim.steps % clock_every == 0:
            node.publish(K.SIM_CLOCK, M.Clock(node.header(), achieved))


def main(argv: list[str] | None = None) -> int:
    return run_service("sim", SimService, argv, loop=loop)
