from dataclasses import dataclass, field


@dataclass
class DemoTalkerParams:
    rate: float = field(default=20.0, metadata={"doc": "Range messages per second of sim time", "unit": "Hz",
                                                 "min": 0.1, "max": 1000.0})
    altitude: float = field(default=1.0, metadata={"doc": "mean of the published range", "unit": "m", "min": 0.0})
    amplitude: float = field(default=0.2, metadata={"doc": "amplitude of its sine wave", "unit": "m", "min": 0.0})
    period: float = field(default=4.0, metadata={"doc": "period of the sine wave", "unit": "s", "min": 0.01})
