"""The policy pilot (`arsquad fly`): flies a policy file through MAVLink.

Pure parts: `telemetry` (telemetry -> state), `setpoint` (action -> setpoint), `safety`,
`identify` (who is at the other end). `link` is the MAVLink session, `px4` PX4's flight
sequence (also arsquad's own vehicle), `ardupilot` ArduCopter's, `pilot` the flight itself
(`Pilot`: picks the sequence from the autopilot's heartbeat), `cli` the `fly` verb. Imports the shared top
level of `bridge`, never bridge.autopilot or bridge.sitl.
"""
