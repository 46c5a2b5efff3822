"""Telemetry: what the vehicle streams, when (simulated time), and the messages of its own state.

Streams run at PX4's default rates for the onboard link; SET_MESSAGE_INTERVAL changes them (-1
off, 0 default; one rate per vehicle, shared by its links). A stream faster than the physics
step goes out every step. The truth-derived messages are the shared encoders of
`bridge.messages`; SYS_STATUS and BATTERY_STATUS, which report this autopilot's health and
battery model, are encoded here. TIMESYNC requests and PINGs are answered here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim.layout import C
from bridge import messages
from bridge.autopilot.battery import BatterySpec, BatteryState
from bridge.messages import INT16_MAX, UINT16_MAX

if TYPE_CHECKING:
    from bridge.autopilot.vehicle import Vehicle

# PX4's default rates (Hz) for the onboard link; SET_MESSAGE_INTERVAL changes them
DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    mavlink.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: 30.0,
}

# the sensors and controllers SYS_STATUS reports present, enabled and (unless crashed) healthy;
# MAVSDK's health: gyro/accel/mag bits -> calibration ok, GPS -> global (and local) position ok,
# PREARM_CHECK -> armable
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)



def sys_status(
    healthy: bool, battery_spec: BatterySpec, battery: BatteryState, load_permille: int, comm_errors: int
) -> mavlink.MAVLink_sys_status_message:
    health = SENSORS if healthy else SENSORS & ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    voltage = battery.voltage_v if math.isfinite(battery.voltage_v) else 0.0
    return mavlink.MAVLink_sys_status_message(
        SENSORS, SENSORS, health, max(0, min(1000, load_permille)), int(round(voltage * 1000.0)),
        int(round(battery.current_a * 100.0)), int(round(battery.remaining(battery_spec) * 100.0)),
        0, min(comm_errors, UINT16_MAX), 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def battery_status(spec: BatterySpec, battery: BatteryState) -> mavlink.MAVLink_battery_status_message:
    remaining = battery.remaining(spec)
    voltage = battery.voltage_v if math.isfinite(battery.voltage_v) else 0.0
    cells = [UINT16_MAX] * 10
    for i in range(min(spec.n_cells, 10)):
        cells[i] = int(round(voltage / spec.n_cells * 1000.0))
    time_left = int(remaining * spec.capacity_mah * 3.6 / battery.current_a) if battery.current_a > 0 else 0
    charge_state = (
        mavlink.MAV_BATTERY_CHARGE_STATE_OK if remaining > 0.15
        else mavlink.MAV_BATTERY_CHARGE_STATE_LOW if remaining > 0.07
        else mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
    )  # fmt: skip
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX, cells,
        int(round(battery.current_a * 100.0)), int(round(battery.consumed_mah)),
        int(round(battery.energy_j / 100.0)), int(round(remaining * 100.0)), time_left, charge_state,
        [0, 0, 0, 0], 0, 0,
    )  # fmt: skip


@dataclass
class Stream:
    default_interval_us: int
    interval_us: int  # <= 0: off
    next_due_us: int = 0


class Telemetry:
    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.streams = {
            mid: Stream(int(round(1e6 / hz)), int(round(1e6 / hz))) for mid, hz in DEFAULT_RATES_HZ.items()
        }
        self._stream_order = sorted(self.streams.items())
        self.builders: dict[int, Callable[[], Any]] = self._builders()

    def _builders(self) -> dict[int, Callable[[], Any]]:
        m, v = mavlink, self.v
        truth = v.truth
        return {
            m.MAVLINK_MSG_ID_HEARTBEAT: lambda: messages.heartbeat(v.mode, v.armed),
            m.MAVLINK_MSG_ID_SYS_STATUS: lambda: sys_status(
                v.commander.healthy(), v.battery_spec, v.battery, v.load_permille, sum(v.bad_input.values())),
            m.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: messages.system_time(v.config.unix_start_us + v.t_us, v.t_us),
            m.MAVLINK_MSG_ID_GPS_RAW_INT: lambda: messages.gps_raw_int(truth(), v.origin),
            m.MAVLINK_MSG_ID_ATTITUDE: lambda: messages.attitude(truth()),
            m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: lambda: messages.attitude_quaternion(truth()),
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: messages.local_position_ned(truth()),
            m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda: messages.global_position_int(truth(), v.origin, v.home_ned_m[2]),
            m.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: lambda: messages.servo_output_raw(truth(), v.armed),
            m.MAVLINK_MSG_ID_MISSION_CURRENT: lambda: v.navigator.mission.current_message(),
            m.MAVLINK_MSG_ID_VFR_HUD: lambda: messages.vfr_hud(truth(), v.origin, v.command[C.THRUST] if v.level == "ctbr" else 0.0),
            m.MAVLINK_MSG_ID_HIGHRES_IMU: lambda: messages.highres_imu(truth(), v.origin),
            m.MAVLINK_MSG_ID_TIMESYNC: lambda: messages.timesync_request(v.t_us),
            m.MAVLINK_MSG_ID_BATTERY_STATUS: lambda: battery_status(v.battery_spec, v.battery),
            m.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: messages.extended_sys_state(v.landed_state()),
            m.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: lambda: messages.actuator_output_status(truth()),
            m.MAVLINK_MSG_ID_ODOMETRY: lambda: messages.odometry(truth()),
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: messages.autopilot_version(v.sysid),
            m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda: messages.gps_global_origin(v.origin, v.t_us),
        }  # fmt: skip

    def home_position(self):
        return messages.home_position(self.v.t_us, self.v.origin, self.v.home_ned_m)

    def build(self, msg_id: int):
        """The message `msg_id` of now (REQUEST_MESSAGE), or None if this vehicle has none."""
        builder = self.builders.get(msg_id)
        return None if builder is None else builder()

    def send_due(self) -> None:
        """Every stream whose time has come, in ascending message id (a lockstep step's telemetry)."""
        v = self.v
        t = v.t_us
        for msg_id, s in self._stream_order:
            if s.interval_us <= 0 or t < s.next_due_us:
                continue
            v.send(self.builders[msg_id]())
            s.next_due_us += s.interval_us
            if s.next_due_us <= t:  # behind (a slow stream after a pause, or faster than physics)
                s.next_due_us = t + s.interval_us if s.interval_us > v.physics_dt_s * 1e6 else t + 1

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 off, 0 the default, else that interval; False if refused."""
        stream = self.streams.get(msg_id)
        if stream is None or not (interval_us == -1 or interval_us >= 0):
            return False
        if interval_us == -1:
            stream.interval_us = 0
        elif interval_us == 0:
            stream.interval_us = stream.default_interval_us
        else:
            stream.interval_us = max(int(interval_us), 1)  # faster than the physics step: every step
        stream.next_due_us = self.v.t_us
        return True

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL's answer: the interval, -1 when off, 0 when not streamed."""
        stream = self.streams.get(msg_id)
        return 0 if stream is None else (stream.interval_us if stream.interval_us > 0 else -1)

    def on_timesync(self, msg, peer, wall_s: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock (ns), echo theirs
            self.v.send(mavlink.MAVLink_timesync_message(self.v.t_us * 1000, msg.ts1), peer)

    def on_ping(self, msg, peer, wall_s: float) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not an answer to us
            self.v.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), peer)
