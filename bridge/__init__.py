"""All MAVLink of arsquad, in three roles (bridge/README.md): `autopilot` (arsquad's own PX4-like
flight controller, `arsquad sim`), `pilot` (the policy pilot, `arsquad fly`) and `sitl`
(arsquad's physics under a real autopilot's SITL). They share this top level (links, endpoints,
PX4 mode encoding, geodesy, the message encoding at the NED/FRD boundary) and never import each
other.

Import this package's modules only after `MAVLINK20=1` is in the environment if you also use
pymavlink's mavutil; the bridge itself always speaks MAVLink 2 (pymavlink's v20 common dialect).
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 only, for any mavutil use in this process
