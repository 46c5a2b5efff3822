"""Telemetry encoding (pure): the simulator's truth (ENU/FLU) as MAVLink messages (NED/FRD).

`truth_ned_frd` is the one place where the state is converted to MAVLink's frames; every message
builder below reads its result. Builders return pymavlink message objects of the common dialect
(MAVLink 2), which a link packs with its own sequence numbers; nothing here touches a socket.

Units as MAVLink: angles rad, rates rad/s, positions m (LOCAL_POSITION_NED) or degE7/mm
(GLOBAL_POSITION_INT), velocities m/s or cm/s, accelerations m/s^2, magnetic field gauss,
pressure hPa, times us or ms since boot (boot = simulated time 0).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from arsquad.sim import frames
from arsquad.sim.layout import S
from bridge import geo
from bridge.modes import Mode, base_mode_flags, encode_custom_mode

UINT16_MAX = 65535
INT16_MAX = 32767
INT32_MAX = 2**31 - 1
EARTH_FIELD_NED_GAUSS = np.array([0.21, 0.015, 0.42])  # mid-latitude field, as PX4 SITL's default
SEA_LEVEL_PRESSURE_HPA = 1013.25

# what this vehicle says about itself in AUTOPILOT_VERSION (bridge/autopilot/README.md, "Detecting arsquad")
VENDOR_ID = 0x4152  # "AR"
PRODUCT_ID = 0x5351  # "SQ"
FLIGHT_CUSTOM_VERSION = b"arsquad\x00"  # 8 bytes; PX4 puts its git hash here
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # reports PX4 v1.14.0, release
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


flu_to_frd = frames.flu_to_frd  # (one conversion module: arsquad.sim.frames)
quat_enu_flu_to_ned_frd = frames.quat_enu_flu_to_ned_frd


class Truth:
    """The vehicle's true state in MAVLink's frames, SI units (float64; messages round to float32).

    `truth_ned_frd` builds it; each field is converted (through arsquad.sim.frames) the first time
    a message needs it, so a step whose telemetry needs only the attitude pays only for that."""

    def __init__(
        self, time_us: int, state_row: np.ndarray, accel_enu_m_s2: np.ndarray, gravity_m_s2: float, max_rotor_speed_rad_s: float
    ) -> None:
        self.time_us = int(time_us)
        self._s = state_row
        self._a_enu = np.asarray(accel_enu_m_s2, dtype=float)
        self._g = gravity_m_s2
        self._w_max = max_rotor_speed_rad_s

    @functools.cached_property
    def _pva_ned(self) -> np.ndarray:
        return frames.enu_to_ned(np.stack([self._s[S.POS], self._s[S.VEL], self._a_enu]))

    @property
    def p_ned_m(self) -> np.ndarray:
        return self._pva_ned[0]

    @property
    def v_ned_m_s(self) -> np.ndarray:
        return self._pva_ned[1]

    @property
    def a_ned_m_s2(self) -> np.ndarray:
        return self._pva_ned[2]

    @functools.cached_property
    def q_ned_frd(self) -> np.ndarray:
        """wxyz, body FRD -> world NED."""
        return quat_enu_flu_to_ned_frd(self._s[S.QUAT])

    @functools.cached_property
    def euler_frd_rad(self) -> np.ndarray:
        """roll, pitch, yaw (yaw from north, clockwise)."""
        return frames.euler_from_quat(self.q_ned_frd)

    @functools.cached_property
    def rates_frd_rad_s(self) -> np.ndarray:
        return flu_to_frd(self._s[S.RATES])

    @functools.cached_property
    def _imu_frd(self) -> np.ndarray:
        # specific force = acceleration - gravity (at rest: 1 g up, i.e. z = -g in FRD), and the
        # earth's magnetic field, both rotated from NED into the body (FRD) in one go
        f_ned = self.a_ned_m_s2 - np.array([0.0, 0.0, self._g])
        return frames.quat_rotate(frames.quat_conjugate(self.q_ned_frd), np.stack([f_ned, EARTH_FIELD_NED_GAUSS]))

    @property
    def specific_force_frd_m_s2(self) -> np.ndarray:
        """What an accelerometer measures."""
        return self._imu_frd[0]

    @property
    def mag_frd_gauss(self) -> np.ndarray:
        return self._imu_frd[1]

    @functools.cached_property
    def rotor_fraction(self) -> np.ndarray:
        """(4,) rotor speed / max: the motor outputs."""
        return np.clip(self._s[S.ROTORS] / self._w_max, 0.0, 1.0)


def truth_ned_frd(
    time_us: int, state_row: np.ndarray, accel_enu_m_s2: np.ndarray, gravity_m_s2: float, max_rotor_speed_rad_s: float
) -> Truth:
    """The one conversion of a state row (ENU/FLU, arsquad.sim.layout) to NED/FRD."""
    return Truth(time_us, np.array(state_row, dtype=float), accel_enu_m_s2, gravity_m_s2, max_rotor_speed_rad_s)


def _ms(t: Truth) -> int:
    return (t.time_us // 1000) & 0xFFFFFFFF


def _f(x) -> float:
    return float(x)


# ---- identity ---------------------------------------------------------------------------------
def heartbeat(mode: Mode, armed: bool) -> mavlink.MAVLink_heartbeat_message:
    status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode_flags(mode, armed),
        encode_custom_mode(mode), status, 3,
    )  # fmt: skip


def autopilot_version(sysid: int) -> mavlink.MAVLink_autopilot_version_message:
    uid = (VENDOR_ID << 48) | (PRODUCT_ID << 32) | sysid
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, 0, 0,
        list(FLIGHT_CUSTOM_VERSION), [0] * 8, [0] * 8, VENDOR_ID, PRODUCT_ID, uid, [0] * 18,
    )  # fmt: skip


# ---- telemetry --------------------------------------------------------------------------------
def attitude(t: Truth) -> mavlink.MAVLink_attitude_message:
    r, p, y = t.euler_frd_rad
    wx, wy, wz = t.rates_frd_rad_s
    return mavlink.MAVLink_attitude_message(_ms(t), _f(r), _f(p), _f(y), _f(wx), _f(wy), _f(wz))


def attitude_quaternion(t: Truth) -> mavlink.MAVLink_attitude_quaternion_message:
    w, x, y, z = t.q_ned_frd
    wx, wy, wz = t.rates_frd_rad_s
    return mavlink.MAVLink_attitude_quaternion_message(
        _ms(t), _f(w), _f(x), _f(y), _f(z), _f(wx), _f(wy), _f(wz), [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(t: Truth) -> mavlink.MAVLink_local_position_ned_message:
    x, y, z = t.p_ned_m
    vx, vy, vz = t.v_ned_m_s
    return mavlink.MAVLink_local_position_ned_message(_ms(t), _f(x), _f(y), _f(z), _f(vx), _f(vy), _f(vz))


def odometry(t: Truth) -> mavlink.MAVLink_odometry_message:
    """Position, velocity and attitude as PX4 streams them: pose and velocity both in the local
    NED frame (frame_id = child_frame_id = LOCAL_NED), rates FRD; the truth has no covariance
    (NaN first elements: unknown), full quality."""
    x, y, z = t.p_ned_m
    vx, vy, vz = t.v_ned_m_s
    wx, wy, wz = t.rates_frd_rad_s
    unknown = [math.nan] + [0.0] * 20
    return mavlink.MAVLink_odometry_message(
        t.time_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, _f(x), _f(y), _f(z),
        [_f(c) for c in t.q_ned_frd], _f(vx), _f(vy), _f(vz), _f(wx), _f(wy), _f(wz), unknown, unknown,
        0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
    )  # fmt: skip


def gps_global_origin(origin: geo.Origin, time_us: int) -> mavlink.MAVLink_gps_global_origin_message:
    """The origin of the local NED frame (degE7, mm AMSL)."""
    return mavlink.MAVLink_gps_global_origin_message(
        int(round(origin.lat_deg * 1e7)), int(round(origin.lon_deg * 1e7)), int(round(origin.alt_amsl_m * 1000.0)), int(time_us)
    )


def heading_cdeg(t: Truth) -> int:
    return int(round(math.degrees(t.euler_frd_rad[2]) * 100.0)) % 36000


def global_position_int(t: Truth, origin: geo.Origin, home_z_ned_m: float) -> mavlink.MAVLink_global_position_int_message:
    lat, lon, alt = geo.to_global(origin, *t.p_ned_m)
    vx, vy, vz = t.v_ned_m_s
    return mavlink.MAVLink_global_position_int_message(
        _ms(t), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
        int(round((home_z_ned_m - t.p_ned_m[2]) * 1000.0)),
        _cm_s(vx), _cm_s(vy), _cm_s(vz), heading_cdeg(t),
    )  # fmt: skip


def _cm_s(v: float) -> int:
    return int(max(-32768, min(32767, round(v * 100.0))))


def pressure_hpa(alt_amsl_m: float) -> float:
    """International standard atmosphere below 11 km."""
    return SEA_LEVEL_PRESSURE_HPA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def highres_imu(t: Truth, origin: geo.Origin) -> mavlink.MAVLink_highres_imu_message:
    ax, ay, az = t.specific_force_frd_m_s2
    gx, gy, gz = t.rates_frd_rad_s
    mag_frd = t.mag_frd_gauss
    alt = origin.alt_amsl_m - float(t.p_ned_m[2])
    fields_updated = 0x1FFF  # acc, gyro, mag, abs/diff pressure, pressure alt, temperature
    return mavlink.MAVLink_highres_imu_message(
        t.time_us, _f(ax), _f(ay), _f(az), _f(gx), _f(gy), _f(gz),
        _f(mag_frd[0]), _f(mag_frd[1]), _f(mag_frd[2]),
        pressure_hpa(alt), 0.0, alt, 15.0 - 0.0065 * alt, fields_updated, 0,
    )  # fmt: skip


def extended_sys_state(landed_state: int) -> mavlink.MAVLink_extended_sys_state_message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, landed_state)


def home_position(time_us: int, origin: geo.Origin, home_ned_m: np.ndarray) -> mavlink.MAVLink_home_position_message:
    lat, lon, alt = geo.to_global(origin, *home_ned_m)
    x, y, z = (float(v) for v in home_ned_m)
    return mavlink.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
        x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(time_us),
    )  # fmt: skip


def servo_output_raw(t: Truth, armed: bool) -> mavlink.MAVLink_servo_output_raw_message:
    """PWM 1000..2000 us from the rotor speeds (disarmed: 900, PX4's disarmed value)."""
    pwm = [int(round(1000 + 1000 * f)) if armed else 900 for f in t.rotor_fraction]
    return mavlink.MAVLink_servo_output_raw_message((t.time_us & 0xFFFFFFFF), 0, *pwm, *([0] * 12))


def actuator_output_status(t: Truth) -> mavlink.MAVLink_actuator_output_status_message:
    """The four rotor speeds as fractions of the maximum (0..1), outputs 0-3 active."""
    actuator = [float(f) for f in t.rotor_fraction] + [0.0] * 28
    return mavlink.MAVLink_actuator_output_status_message(t.time_us, 0b1111, actuator)


def system_time(unix_us: int, t_us: int) -> mavlink.MAVLink_system_time_message:
    return mavlink.MAVLink_system_time_message(int(unix_us), (t_us // 1000) & 0xFFFFFFFF)


def gps_raw_int(t: Truth, origin: geo.Origin) -> mavlink.MAVLink_gps_raw_int_message:
    lat, lon, alt = geo.to_global(origin, *t.p_ned_m)
    ground_speed = math.hypot(t.v_ned_m_s[0], t.v_ned_m_s[1])
    cog = int(round(math.degrees(math.atan2(t.v_ned_m_s[1], t.v_ned_m_s[0])) * 100.0)) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        t.time_us, mavlink.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round(alt * 1000.0)), 70, 100, int(round(ground_speed * 100.0)), cog, 16,
        int(round(alt * 1000.0)), 300, 500, 100, 0, 0,
    )  # fmt: skip


def vfr_hud(t: Truth, origin: geo.Origin, collective: float) -> mavlink.MAVLink_vfr_hud_message:
    speed = float(math.hypot(t.v_ned_m_s[0], t.v_ned_m_s[1]))
    return mavlink.MAVLink_vfr_hud_message(
        speed, speed, heading_cdeg(t) // 100, int(round(100 * min(max(collective, 0.0), 1.0))),
        origin.alt_amsl_m - float(t.p_ned_m[2]), -float(t.v_ned_m_s[2]),
    )  # fmt: skip


def timesync_request(t_us: int) -> mavlink.MAVLink_timesync_message:
    return mavlink.MAVLink_timesync_message(0, int(t_us) * 1000)


# ---- replies ----------------------------------------------------------------------------------
def command_ack(command: int, result: int, target_system: int, target_component: int) -> mavlink.MAVLink_command_ack_message:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def statustext(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0)


def message_interval(message_id: int, interval_us: int) -> mavlink.MAVLink_message_interval_message:
    return mavlink.MAVLink_message_interval_message(message_id, interval_us)
