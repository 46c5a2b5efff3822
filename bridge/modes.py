"""PX4 flight modes and their MAVLink encoding (pure).

PX4 packs its mode into HEARTBEAT.custom_mode as `main_mode << 16 | sub_mode << 24`
(px4_custom_mode.h). Main modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6,
STABILIZED 7; AUTO sub modes: READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6. A ground
station switches with COMMAND_LONG DO_SET_MODE: param1 base-mode flags (CUSTOM_MODE_ENABLED set),
param2 main mode, param3 sub mode.

This vehicle has no RC receiver: the manual modes fly as if the sticks were centred (MANUAL,
STABILIZED: level, hover throttle; ACRO: zero rates, hover throttle; ALTCTL: level, hold
altitude; POSCTL: hold position), which is what PX4 does with centred sticks.
"""

from __future__ import annotations

import enum
import math

from pymavlink.dialects.v20 import common as mavlink

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6


class Mode(enum.Enum):
    """A flight mode this vehicle flies: value = (PX4 main mode, PX4 sub mode)."""

    MANUAL = (MAIN_MANUAL, 0)
    ALTCTL = (MAIN_ALTCTL, 0)
    POSCTL = (MAIN_POSCTL, 0)
    AUTO_TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
    AUTO_LOITER = (MAIN_AUTO, SUB_LOITER)
    AUTO_MISSION = (MAIN_AUTO, SUB_MISSION)
    AUTO_RTL = (MAIN_AUTO, SUB_RTL)
    AUTO_LAND = (MAIN_AUTO, SUB_LAND)
    ACRO = (MAIN_ACRO, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    STABILIZED = (MAIN_STABILIZED, 0)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def label(self) -> str:
        """PX4's name, e.g. "AUTO.LOITER"."""
        return self.name.replace("_", ".", 1) if self.main == MAIN_AUTO else self.name

    @property
    def is_auto(self) -> bool:
        return self.main == MAIN_AUTO


def encode_custom_mode(mode: Mode) -> int:
    """HEARTBEAT.custom_mode of a mode, PX4's encoding."""
    return (mode.main << 16) | (mode.sub << 24)


def decode_custom_mode(custom_mode: int) -> Mode | None:
    """The mode a custom_mode encodes, or None when it is not one this vehicle flies."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    return mode_from_main_sub(main, sub)


def mode_from_main_sub(main: int, sub: int) -> Mode | None:
    """The mode of a (main, sub) pair; non-AUTO main modes ignore the sub mode, like PX4."""
    if main != MAIN_AUTO:
        sub = 0
    for mode in Mode:
        if mode.value == (main, sub):
            return mode
    return None


def mode_from_set_mode_params(param1: float, param2: float, param3: float) -> Mode | None:
    """The mode a DO_SET_MODE asks for (param1 base flags, param2 main, param3 sub), or None when
    the parameters are not finite integers, lack CUSTOM_MODE_ENABLED or name no known mode."""
    values = (param1, param2, param3)
    if not all(math.isfinite(v) and v == int(v) and 0 <= v <= 255 for v in values):
        return None
    if not int(param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    return mode_from_main_sub(int(param2), int(param3))


def base_mode_flags(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 fills it for a multicopter in `mode`."""
    f = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        f |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode in (Mode.MANUAL, Mode.STABILIZED, Mode.ACRO, Mode.ALTCTL, Mode.POSCTL):
        f |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode is not Mode.ACRO and (mode is not Mode.OFFBOARD or armed):
        f |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode is Mode.POSCTL or mode.is_auto:
        f |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode.is_auto:
        f |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    # OFFBOARD: neither AUTO nor GUIDED, STABILIZE only when armed (real PX4 1.16's heartbeats:
    # base_mode 1 disarmed, 145 armed)
    return f


def parse_mode_name(text: str) -> Mode:
    """A mode from its PX4 name ("AUTO.LOITER", "POSCTL", case-insensitive); ValueError if unknown."""
    key = text.strip().upper().replace(".", "_")
    try:
        return Mode[key]
    except KeyError:
        known = ", ".join(m.label for m in Mode)
        raise ValueError(f"unknown flight mode {text!r} (known: {known})") from None
