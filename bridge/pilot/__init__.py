"""The policy pilot (`arsquad fly`): flies a policy file through MAVLink.

Pure parts: `telemetry` (telemetry -> state), `setpoint` (action -> setpoint), `safety`,
`identify` (who is at the other end). `link` is the MAVLink session, `px4` PX4's flight
sequence, `pilot` the flight itself (`Pilot`), `cli` the `fly` verb. Imports the shared top
level of `bridge`, never bridge.autopilot or bridge.sitl.
"""
