"""Who is on the other end (pure): an autopilot's heartbeat, arsquad's own vehicle, the control
levels it takes."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from bridge.messages import FLIGHT_CUSTOM_VERSION, PRODUCT_ID, VENDOR_ID


def is_autopilot_heartbeat(msg) -> bool:
    """A HEARTBEAT from an autopilot's component 1 (what MAVSDK discovers too)."""
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)  # fmt: skip


def is_arsquad_autopilot(version) -> bool:
    """AUTOPILOT_VERSION of arsquad's own vehicle (bridge/autopilot/README.md, "Detecting arsquad")."""
    custom = bytes(version.flight_custom_version)
    return version.vendor_id == VENDOR_ID and version.product_id == PRODUCT_ID and custom == FLIGHT_CUSTOM_VERSION


def supported_controls(version) -> tuple[str, ...]:
    """Control levels an autopilot takes: ctbr (SET_ATTITUDE_TARGET) everywhere; motors
    (SET_ACTUATOR_CONTROL_TARGET) only on arsquad's vehicle (PX4 v1.14 dropped it; ArduCopter
    takes no per-motor setpoints from MAVLink)."""
    if version is not None and is_arsquad_autopilot(version):
        return ("ctbr", "motors")
    return ("ctbr",)


def autopilot_name(heartbeat, version) -> str:
    """Who flies: "arsquad sim" (by its AUTOPILOT_VERSION), "PX4" (HEARTBEAT autopilot 12),
    "ArduCopter" (autopilot 3, a quadrotor), else "autopilot N"."""
    if version is not None and is_arsquad_autopilot(version):
        return "arsquad sim"
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "PX4"
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ArduCopter"
    return f"autopilot {heartbeat.autopilot}"


WHY_NO_MOTORS = {
    "PX4": "PX4 v1.14+ has no SET_ACTUATOR_CONTROL_TARGET",
    "ArduCopter": "ArduCopter takes no per-motor setpoints over MAVLink; fly a ctbr policy",
}
