"""arsquad's own PX4-like flight controller (`arsquad sim`), split as PX4 splits its own.

`vehicle.Vehicle` composes the units (commander, land_detector, navigator, offboard, control,
commands, param_server, mission_server, telemetry) around the one dynamics function;
`server` runs vehicles on links; `cli` is the `sim` verb. See bridge/autopilot/README.md.
Imports the shared top level of `bridge` and arsquad.sim, never bridge.pilot or bridge.sitl.
"""
