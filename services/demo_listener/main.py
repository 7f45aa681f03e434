"""Subscribes to sensor/sonar and publishes the running mean range as a MetricsReport on metrics/demo."""

from __future__ import annotations

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service


class RunningMean:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.n = 0
        self.total = 0.0

    def on_range(self, msg: M.Range) -> None:
        self.n += 1
        self.total += msg.range
        self.node.counters["ranges"] = self.n
        if self.n % 20 == 0:
            self.node.publish("metrics/demo", M.MetricsReport(self.node.header(),
                                                              {"mean_range": self.total / self.n, "n": self.n}))


def setup(node: Node) -> RunningMean:
    state = RunningMean(node)
    node.subscribe(K.SENSOR_SONAR, state.on_range, queue="latest")
    return state


def main(argv: list[str] | None = None) -> int:
    return run_service("demo_listener", setup, argv)
