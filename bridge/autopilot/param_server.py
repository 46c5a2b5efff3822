"""The parameter protocol (PX4's mavlink_parameters): list, read by name or index, set.

PARAM_REQUEST_LIST answers every PARAM_VALUE with count and index; PARAM_REQUEST_READ by name
(index -1) or index; PARAM_SET echoes the new value on every link. A refused value, a wrong type
or an unknown name is counted as bad input, and the unchanged value is echoed to the sender
(unknown names get no answer, as PX4)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from bridge.autopilot.params import decode_value, physics_steps

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle


def param_name(raw) -> str:
    """A param_id field as text (pymavlink gives str or bytes, NUL-padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class ParamServer:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle

    def value_message(self, name: str):
        params = self.v.params
        value, ptype = params.wire(name)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), value, ptype, len(params), params.index(name))

    def on_request_list(self, msg, peer, wall_s: float) -> None:
        for spec in self.v.params.specs:
            self.v.send(self.value_message(spec.name), peer)

    def on_request_read(self, msg, peer, wall_s: float) -> None:
        v = self.v
        name = param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(v.params):
                v.reject("unknown_param", f"index {msg.param_index}")
                return
            name = v.params.specs[msg.param_index].name
        elif name not in v.params:
            v.reject("unknown_param", f"name {name!r}")
            return
        v.send(self.value_message(name), peer)

    def on_set(self, msg, peer, wall_s: float) -> None:
        v = self.v
        name = param_name(msg.param_id)
        if name not in v.params:
            v.reject("unknown_param", f"name {name!r}")
            return
        spec = v.params.spec(name)
        expected = {"INT32": mavlink.MAV_PARAM_TYPE_INT32, "REAL32": mavlink.MAV_PARAM_TYPE_REAL32}[spec.type]
        if msg.param_type != expected:
            v.reject("bad_param_value", f"{name}: param_type {msg.param_type}, expected {expected}")
            v.send(self.value_message(name), peer)  # the unchanged value tells the sender
            return
        try:
            self.set(name, decode_value(msg.param_value, spec.type))
        except ValueError as exc:
            v.reject("bad_param_value", str(exc))
            v.send(self.value_message(name), peer)
            return
        v.send(self.value_message(name))  # PX4 announces a change on every link

    def set(self, name: str, value: float) -> None:
        """Set a parameter (ValueError with the reason if it is unknown or not allowed)."""
        v = self.v
        reason = v.params.check(name, value) or self._rule(name, value)
        if reason is not None:
            raise ValueError(reason)
        v.params.set(name, value)
        v.refresh_derived()

    def _rule(self, name: str, value: float) -> str | None:
        if name == "SIM_CTRL_DT":
            try:
                physics_steps(value, self.v.config.vehicle)
            except ValueError as exc:
                return str(exc)
        return None
