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
    (SET_ACTUATOR_CONTROL_TARGET) only on arsquad's vehicle (PX4 v1.14 dropped it)."""
    if version is not None and is_arsquad_autopilot(version):
        return ("ctbr", "motors")
    return ("ctbr",)
