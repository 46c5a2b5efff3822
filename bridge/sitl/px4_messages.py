"""PX4 simulator_mavlink messages (pure): sensor readings to HIL_SENSOR / HIL_GPS, the truth to
HIL_STATE_QUATERNION, and what PX4 sends back (HIL_ACTUATOR_CONTROLS, SET_MESSAGE_INTERVAL).

Units as PX4's simulator_mavlink reads them: HIL_SENSOR accel m/s^2 and gyro rad/s in body FRD,
mag gauss, pressure hPa, pressure_alt m, temperature deg C, `fields_updated` saying which groups
are fresh (PX4 takes a group only when all its bits are set); HIL_GPS lat/lon degE7, alt mm,
eph/epv cm, velocities cm/s NED, cog cdeg; HIL_STATE_QUATERNION quaternion NED<-FRD, rates rad/s,
lat/lon degE7, alt mm, velocities cm/s, acceleration mG.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from bridge import geo
from bridge.messages import Truth, command_ack  # noqa: F401  (command_ack: replies to PX4's commands)
from bridge.messages import _cm_s  # m/s -> int16 cm/s, as every bridge message
from bridge.sitl.px4_sensors import GpsFix, ImuBaro

# HIL_SENSOR fields_updated groups (PX4 simulator_mavlink SensorSource)
ACCEL_FIELDS = 0b111
GYRO_FIELDS = 0b111000
MAG_FIELDS = 0b111000000
BARO_FIELDS = 0b1101000000000  # abs_pressure, pressure_alt, temperature
LOCKSTEP_IMU_ID = 0  # the HIL_SENSOR id whose time_usec sets PX4's clock
ARMED_FLAG = 128  # HIL_ACTUATOR_CONTROLS mode: MAV_MODE_FLAG_SAFETY_ARMED
GPS_FIX_3D = 3
GPS_SATELLITES = 16
GPS_EPH_CM = 30
GPS_EPV_CM = 40
COG_UNKNOWN = 65535
G0_M_S2 = 9.80665  # mG per m/s^2 is 1000 / G0


def hil_sensor_values(v: tuple, mag: bool, baro: bool, sensor_id: int = LOCKSTEP_IMU_ID) -> tuple:
    """HIL_SENSOR's fields, in its constructor's order, from `px4_sensors.imu_baro_values`'
    tuple: IMU always; mag and baro marked fresh only when `mag` / `baro`."""
    fields = ACCEL_FIELDS | GYRO_FIELDS | (MAG_FIELDS if mag else 0) | (BARO_FIELDS if baro else 0)
    return (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9],
            float(v[10]), 0.0, float(v[11]), float(v[12]), fields, sensor_id)  # fmt: skip


def hil_sensor(r: ImuBaro, mag: bool, baro: bool, sensor_id: int = LOCKSTEP_IMU_ID) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR: IMU always; mag and baro marked fresh only when `mag` / `baro`."""
    v = (r.time_us, *r.accel_frd_m_s2.tolist(), *r.gyro_frd_rad_s.tolist(), *r.mag_frd_gauss.tolist(),
         r.abs_pressure_hpa, r.pressure_alt_m, r.temperature_c)  # fmt: skip
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_values(v, mag, baro, sensor_id))


def hil_gps_values(fix: GpsFix, utc_us: int) -> tuple:
    """HIL_GPS's fields, in its constructor's order: a 3D fix; `utc_us` is the UTC time PX4
    stores as the fix's time."""
    vn, ve, vd = (float(v) for v in fix.v_ned_m_s)
    ground = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if ground > 0.1 else COG_UNKNOWN
    return (
        int(utc_us), GPS_FIX_3D, int(round(fix.lat_deg * 1e7)), int(round(fix.lon_deg * 1e7)),
        int(round(fix.alt_amsl_m * 1000.0)), GPS_EPH_CM, GPS_EPV_CM, min(int(round(ground * 100.0)), 65534),
        _cm_s(vn), _cm_s(ve), _cm_s(vd), cog, GPS_SATELLITES, 0, 0,
    )  # fmt: skip


def hil_gps(fix: GpsFix, utc_us: int) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS: a 3D fix; `utc_us` is the UTC time PX4 stores as the fix's time."""
    return mavlink.MAVLink_hil_gps_message(*hil_gps_values(fix, utc_us))


def hil_state_quaternion_values(t, origin: geo.Origin) -> tuple:
    """HIL_STATE_QUATERNION's fields, in its constructor's order, from a `Truth` or a
    `bridge.sitl.step_truth.StepTruth`: the ground truth PX4 logs beside its estimate."""
    lat, lon, alt = geo.to_global(origin, *t.p_ned_m)
    vx, vy, vz = (float(v) for v in t.v_ned_m_s)
    speed = min(int(round(math.sqrt(vx * vx + vy * vy + vz * vz) * 100.0)), 65535)
    ax, ay, az = (int(max(-32768, min(32767, round(a / G0_M_S2 * 1000.0)))) for a in t.a_ned_m_s2)
    wx, wy, wz = (float(w) for w in t.rates_frd_rad_s)
    return (
        t.time_us, [float(q) for q in t.q_ned_frd], wx, wy, wz,
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
        _cm_s(vx), _cm_s(vy), _cm_s(vz), speed, speed, ax, ay, az,
    )  # fmt: skip


def hil_state_quaternion(t: Truth, origin: geo.Origin) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION: the ground truth PX4 logs beside its estimate."""
    return mavlink.MAVLink_hil_state_quaternion_message(*hil_state_quaternion_values(t, origin))


def actuator_controls(msg) -> tuple[int, list[float], bool]:
    """(time_usec, controls[16], armed) of a HIL_ACTUATOR_CONTROLS."""
    return int(msg.time_usec), list(msg.controls), bool(msg.mode & ARMED_FLAG)


def actuator_controls_values(wire: tuple) -> tuple[int, tuple, bool]:
    """`actuator_controls` of a HIL_ACTUATOR_CONTROLS' fields in wire order (time_usec, flags,
    controls[16], mode), as `mavlink_wire.Deframer` decodes them."""
    return int(wire[0]), wire[2:18], bool(wire[18] & ARMED_FLAG)


def message_interval_request(msg) -> tuple[int, float] | None:
    """(message id, interval us; <= 0 off) of a COMMAND_LONG SET_MESSAGE_INTERVAL, else None."""
    if msg.get_type() != "COMMAND_LONG" or msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return None
    return int(msg.param1), float(msg.param2)
