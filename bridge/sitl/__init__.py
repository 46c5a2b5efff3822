"""arsquad's physics serving real autopilots' SITL (`arsquad sitl ...`).

`px4_*`: PX4's simulator_mavlink interface (PX4 is the TCP client of port 4560+N; HIL_SENSOR,
HIL_GPS and HIL_STATE_QUATERNION in, HIL_ACTUATOR_CONTROLS out, lockstep), the PX4 airframes
generated from arsquad's vehicle presets, and a launcher that runs PX4 in a private folder.
This package imports the shared top level of `bridge` and `arsquad.sim`, never `bridge.autopilot`
or `bridge.pilot`. See bridge/sitl/README.md.
"""
