"""Missions: items, their validation, and the MAVLink mission protocol's two handshakes.

Upload:   peer MISSION_COUNT -> vehicle MISSION_REQUEST_INT(0) -> peer MISSION_ITEM_INT(0) -> ...
          -> vehicle MISSION_ACK (ACCEPTED, or the first item's error). The new plan replaces the
          old one only when the whole upload succeeded.
Download: peer MISSION_REQUEST_LIST -> vehicle MISSION_COUNT -> peer MISSION_REQUEST_INT(i) ->
          vehicle MISSION_ITEM_INT(i) ... -> peer MISSION_ACK.
MISSION_CLEAR_ALL -> MISSION_ACK. Only the mission type MISSION holds items: fence and rally
plans download as empty and refuse uploads (MAV_MISSION_UNSUPPORTED).

Retries use the wall clock (a transport matter; simulated time may be frozen in lockstep): an
item not arriving within RETRY_S is requested again, MAX_RETRIES times, then the upload is
cancelled with MAV_MISSION_OPERATION_CANCELLED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bridge import geo

MAX_ITEMS = 500
RETRY_S = 0.5
MAX_RETRIES = 5

NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16: p1 hold s, p2 acceptance radius m, p4 yaw deg
NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM  # 17
NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME  # 19: p1 time s
NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED  # 178: p2 speed m/s (-1 no change)
NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF}
DO_COMMANDS = {DO_CHANGE_SPEED}
POSITIONAL = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF}
AMSL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
RELATIVE_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,  # flat ground
}  # fmt: skip
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES


@dataclass(frozen=True)
class Item:
    """One mission item, in MISSION_ITEM_INT's encoding (x, y: latitude, longitude in degE7)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg) -> "Item":
        """From MISSION_ITEM_INT, or the legacy MISSION_ITEM (x, y in degrees as floats)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            x = int(round(x * 1e7)) if math.isfinite(x) and abs(x) < 1e3 else 2**31 - 1
            y = int(round(y * 1e7)) if math.isfinite(y) and abs(y) < 1e3 else 2**31 - 1
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                   msg.param1, msg.param2, msg.param3, msg.param4, int(x), int(y), msg.z)  # fmt: skip

    def to_int_message(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, mavlink.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip

    def to_float_message(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_message:
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x * 1e-7,
            self.y * 1e-7, self.z, mavlink.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


def validate(item: Item) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT error of an item this vehicle cannot fly."""
    if item.command not in NAV_COMMANDS | DO_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in POSITIONAL:
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        latlon_given = not (item.x == 0 and item.y == 0)
        if item.command in (NAV_LAND, NAV_TAKEOFF) and not latlon_given:
            pass  # "here": land or take off at the current position
        elif not -90e7 <= item.x <= 90e7:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        elif not -180e7 <= item.y <= 180e7:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if item.command != NAV_LAND and not (math.isfinite(item.z) and -1000.0 <= item.z <= 10000.0):
            return mavlink.MAV_MISSION_INVALID_PARAM7
    if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) and not (math.isfinite(item.param1) and item.param1 >= 0):
        return mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 < 0:
        return mavlink.MAV_MISSION_INVALID_PARAM2
    if item.command == DO_CHANGE_SPEED and not math.isfinite(item.param2):
        return mavlink.MAV_MISSION_INVALID_PARAM2
    return mavlink.MAV_MISSION_ACCEPTED


def item_target_ned(item: Item, origin: geo.Origin, home_ned_m: np.ndarray, here_ned_m: np.ndarray) -> np.ndarray:
    """(3,) NED position an item flies to; latitude/longitude 0/0 on land/takeoff means "here",
    a NaN altitude keeps the current one, relative frames count from home's altitude."""
    if item.x == 0 and item.y == 0 and item.command in (NAV_LAND, NAV_TAKEOFF):
        north, east = float(here_ned_m[0]), float(here_ned_m[1])
    else:
        north, east, _ = geo.to_local(origin, item.lat_deg, item.lon_deg, origin.alt_amsl_m)
    if not math.isfinite(item.z):
        down = float(here_ned_m[2])
    elif item.frame in AMSL_FRAMES:
        down = origin.alt_amsl_m - item.z
    else:
        down = float(home_ned_m[2]) - item.z
    return np.array([north, east, down])


# ---- the protocol -----------------------------------------------------------------------------
Peer = Any  # opaque to this module: where replies go (the vehicle's source address)
Reply = tuple[Any, Peer]


@dataclass
class _Upload:
    peer: Peer
    sysid: int
    compid: int
    count: int
    items: list[Item] = field(default_factory=list)
    last_request_wall_s: float = 0.0
    retries: int = 0


class MissionProtocol:
    """The vehicle's side of the mission protocol; holds the accepted plan.

    Every handler returns the replies to send; `changed` is set when a new plan was accepted
    (or cleared), for the vehicle to restart its mission from the first item."""

    def __init__(self) -> None:
        self.plan: tuple[Item, ...] = ()
        self.changed = False
        self._upload: _Upload | None = None

    def _ack(self, sysid: int, compid: int, result: int, mission_type: int, peer: Peer) -> Reply:
        return mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type), peer

    def _request(self, up: _Upload, seq: int, now_s: float) -> Reply:
        up.last_request_wall_s = now_s
        return mavlink.MAVLink_mission_request_int_message(up.sysid, up.compid, seq, mavlink.MAV_MISSION_TYPE_MISSION), up.peer

    def on_count(self, msg, peer: Peer, now_s: float) -> list[Reply]:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type, peer)]
        if msg.count > MAX_ITEMS:
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_NO_SPACE, msg.mission_type, peer)]
        if msg.count == 0:
            self._upload = None
            self.plan, self.changed = (), True
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type, peer)]
        self._upload = _Upload(peer, sysid, compid, msg.count)
        return [self._request(self._upload, 0, now_s)]

    def on_item(self, msg, peer: Peer, now_s: float) -> list[Reply]:
        up = self._upload
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type, peer)]
        if up is None or (sysid, compid) != (up.sysid, up.compid):
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_DENIED, msg.mission_type, peer)]
        expected = len(up.items)
        if msg.seq != expected:
            # a duplicate or one out of order: ask again for the one we need (MAVLink's rule)
            return [self._request(up, expected, now_s)] if msg.seq < expected else [
                self._ack(sysid, compid, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type, peer)
            ]
        item = Item.from_message(msg)
        result = validate(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            return [self._ack(sysid, compid, result, msg.mission_type, peer)]
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            return [self._request(up, len(up.items), now_s)]
        self.plan, self.changed = tuple(up.items), True
        self._upload = None
        return [self._ack(sysid, compid, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type, peer)]

    def on_request_list(self, msg, peer: Peer) -> list[Reply]:
        count = len(self.plan) if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        return [(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, msg.mission_type), peer)]

    def on_request(self, msg, peer: Peer) -> list[Reply]:
        """MISSION_REQUEST_INT (answered with MISSION_ITEM_INT) or legacy MISSION_REQUEST."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.plan):
            return [self._ack(sysid, compid, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type, peer)]
        item = self.plan[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":
            return [(item.to_float_message(sysid, compid), peer)]
        return [(item.to_int_message(sysid, compid), peer)]

    def on_clear_all(self, msg, peer: Peer) -> list[Reply]:
        if msg.mission_type in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self.plan, self.changed = (), True
            self._upload = None
        return [self._ack(msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_ACCEPTED, msg.mission_type, peer)]

    def poll(self, now_s: float) -> list[Reply]:
        """Re-request an overdue item, or give the upload up."""
        up = self._upload
        if up is None or now_s - up.last_request_wall_s < RETRY_S:
            return []
        if up.retries >= MAX_RETRIES:
            self._upload = None
            return [self._ack(up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_TYPE_MISSION, up.peer)]
        up.retries += 1
        return [self._request(up, len(up.items), now_s)]

    @property
    def uploading(self) -> bool:
        return self._upload is not None
