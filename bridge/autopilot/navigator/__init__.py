"""Navigator (PX4's `navigator`): what the position and AUTO modes fly, one small unit per mode.

`Navigator` holds what the modes share (the position and yaw a mode holds on to, the target of a
takeoff, landing or return) and gives the position controller the setpoint of the current mode:
`hold` (POSCTL, ALTCTL, AUTO.LOITER), `takeoff`, `land`, `rtl` and `mission`.
"""

from bridge.autopilot.navigator.navigator import Navigator

__all__ = ["Navigator"]
