"""flight: the thesis's flight-controller state machine (Algorithms 2-3) with PID (section 3.5).

Pure algorithm modules, no Zenoh: `controller.FlightController` is driven by `main.py`.
"""
