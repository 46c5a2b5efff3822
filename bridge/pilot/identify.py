"""Who is on the other end (pure): an autopilot's heartbeat, arsquad's own vehicle, the control
levels it takes, decided only from what the autopilot sent.

The HEARTBEAT names the autopilot family (12 PX4, 3 ArduPilot); only AUTOPILOT_VERSION tells
arsquad's own vehicle (which also says PX4 in its heartbeat) from PX4. An autopilot whose
AUTOPILOT_VERSION never came is *unconfirmed*: it takes `ctbr` only, and the pilot flies the
heartbeat's family's sequence (arsquad's vehicle follows PX4's rules, so PX4's sequence is right
for both), saying that the version is unconfirmed. `motors` needs arsquad's AUTOPILOT_VERSION,
and a refusal says that this is what is missing, never that the autopilot is PX4.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from bridge.messages import FLIGHT_CUSTOM_VERSION, PRODUCT_ID, VENDOR_ID

FAMILIES = {mavlink.MAV_AUTOPILOT_PX4: "PX4", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduCopter"}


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
    (SET_ACTUATOR_CONTROL_TARGET) only on arsquad's vehicle, known by its AUTOPILOT_VERSION
    (PX4 v1.14 dropped it; ArduCopter takes no per-motor setpoints from MAVLink)."""
    if version is not None and is_arsquad_autopilot(version):
        return ("ctbr", "motors")
    return ("ctbr",)


def heartbeat_family(heartbeat) -> str:
    """What the HEARTBEAT alone says: "PX4" (autopilot 12), "ArduCopter" (3), else "autopilot N"."""
    return FAMILIES.get(heartbeat.autopilot, f"autopilot {heartbeat.autopilot}")


def autopilot_name(heartbeat, version) -> str:
    """Whose sequence flies: "arsquad sim" (by its AUTOPILOT_VERSION), else the heartbeat's
    family ("PX4", "ArduCopter", "autopilot N"); with no version this is the heartbeat's word
    only (`Identity.confirmed` is False)."""
    if version is not None and is_arsquad_autopilot(version):
        return "arsquad sim"
    return heartbeat_family(heartbeat)


WHY_NO_MOTORS = {
    "PX4": "PX4 v1.14+ has no SET_ACTUATOR_CONTROL_TARGET",
    "ArduCopter": "ArduCopter takes no per-motor setpoints over MAVLink; fly a ctbr policy",
}


@dataclass(frozen=True)
class Identity:
    """Who flies, and on what evidence. `version_asked` says how AUTOPILOT_VERSION was asked
    for ("8 requests in 8 s"), for the error when it never came."""

    name: str  # "arsquad sim", "PX4", "ArduCopter", "autopilot N": the sequence's key
    confirmed: bool  # AUTOPILOT_VERSION came (else: the heartbeat's word only)
    family: str  # what the heartbeat says
    controls: tuple[str, ...]
    version_asked: str = ""

    @property
    def label(self) -> str:
        return self.name if self.confirmed else f"{self.name} (heartbeat only; AUTOPILOT_VERSION unconfirmed)"

    def refusal(self, control: str) -> str | None:
        """Why `control` cannot be flown here (one line naming the missing evidence), or None."""
        if control in self.controls:
            return None
        if not self.confirmed and control == "motors":
            return (f"the policy's control level 'motors' needs arsquad's own vehicle, known by its AUTOPILOT_VERSION, "
                    f"and none came ({self.version_asked}); the heartbeat says {self.family} (autopilot family only: "
                    "arsquad's vehicle says PX4 too). A lossy link? Fly a ctbr policy, or retry")  # fmt: skip
        why = WHY_NO_MOTORS.get(self.name, "") if control == "motors" else ""
        return (f"the policy's control level {control!r} cannot be flown on {self.name} "
                f"(it takes {', '.join(self.controls)}{'; ' + why if why else ''})")  # fmt: skip


def identify(heartbeat, version, version_asked: str = "") -> Identity:
    """The Identity from the HEARTBEAT and the AUTOPILOT_VERSION (None: it never came)."""
    return Identity(autopilot_name(heartbeat, version), version is not None, heartbeat_family(heartbeat),
                    supported_controls(version), version_asked)  # fmt: skip
