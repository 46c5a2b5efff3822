"""All MAVLink of arsquad: the built-in simulator as a PX4-like flight controller (`arsquad sim`).

The vehicle wraps the one dynamics function of `arsquad.sim`; it never subclasses it and its
constructors open no sockets. The pure parts (mode encoding, parameters, telemetry encoding,
the position controller, geodesy, battery) are functions over plain values; `vehicle` is the
stateful shell (clock, modes, failsafes, missions) and `server` the loop that owns the sockets.

Import this package's modules only after `MAVLINK20=1` is in the environment if you also use
pymavlink's mavutil; the bridge itself always speaks MAVLink 2 (pymavlink's v20 common dialect).
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 only, for any mavutil use in this process
