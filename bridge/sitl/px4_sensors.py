"""The sensors PX4 reads from its simulator, computed from arsquad's truth (pure; seeded RNG passed in).

Each reading is the truth (`bridge.messages.Truth`: specific force and body rates in FRD, the
Earth field `bridge.messages.EARTH_FIELD_NED_GAUSS` rotated into the body, position and velocity
in NED) plus independent zero-mean Gaussian noise of the standard deviations in `SensorNoise`,
drawn from the generator the caller owns, so a seeded run is reproducible. No bias, no drift, no
delay. The barometer is the international standard atmosphere at the true altitude
(`bridge.messages.pressure_hpa`), noise added to the pressure; pressure_alt is the ISA altitude
of the noisy pressure, temperature the ISA temperature at the true altitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bridge import geo
from bridge.messages import SEA_LEVEL_PRESSURE_HPA, Truth, pressure_hpa

ISA_LAPSE_K_PER_M = 0.0065
ISA_SEA_LEVEL_C = 15.0


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviation of the white noise on each sensor axis (per sample).

    Defaults are of the order of PX4's Gazebo models at 250 Hz (gyro 0.0003 rad/s/sqrt(Hz),
    accel 0.004 m/s^2/sqrt(Hz)), a 0.1 m barometer and a good RTK-less GPS."""

    accel_m_s2: float = 0.05
    gyro_rad_s: float = 0.005
    mag_gauss: float = 0.002
    baro_hpa: float = 0.012  # about 0.1 m of altitude near sea level
    gps_horizontal_m: float = 0.05
    gps_vertical_m: float = 0.1
    gps_velocity_m_s: float = 0.05

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"sensor noise {name} must be a finite number >= 0, got {value}")

    def scaled(self, factor: float) -> SensorNoise:
        """Every sigma times `factor` (0: noiseless)."""
        return SensorNoise(**{k: v * factor for k, v in vars(self).items()})


@dataclass(frozen=True)
class ImuBaro:
    """One HIL_SENSOR's worth of readings (body FRD, SI; pressure hPa, temperature deg C)."""

    time_us: int
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray
    mag_frd_gauss: np.ndarray
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


@dataclass(frozen=True)
class GpsFix:
    """One HIL_GPS's worth: WGS84 degrees, metres above mean sea level, NED velocity m/s."""

    time_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    v_ned_m_s: np.ndarray


def isa_altitude_m(pressure_hpa_: float) -> float:
    """Inverse of `bridge.messages.pressure_hpa` (ISA below 11 km)."""
    return (1.0 - (pressure_hpa_ / SEA_LEVEL_PRESSURE_HPA) ** (1.0 / 5.25588)) / 2.25577e-5


def isa_temperature_c(alt_amsl_m: float) -> float:
    return ISA_SEA_LEVEL_C - ISA_LAPSE_K_PER_M * alt_amsl_m


def imu_baro_values(truth, origin: geo.Origin, noise: SensorNoise, n) -> tuple:
    """`imu_baro` in floats, the noise given: n, 10 standard normal draws (accel xyz, gyro xyz,
    mag xyz, baro); `truth` a `Truth` or a `bridge.sitl.step_truth.StepTruth`. Returns
    (time_us, accel xyz, gyro xyz, mag xyz, abs_pressure_hpa, pressure_alt_m, temperature_c)."""
    fx, fy, fz = truth.specific_force_frd_m_s2
    gx, gy, gz = truth.rates_frd_rad_s
    mx, my, mz = truth.mag_frd_gauss
    sa, sg, sm = noise.accel_m_s2, noise.gyro_rad_s, noise.mag_gauss
    alt = origin.alt_amsl_m - float(truth.p_ned_m[2])
    p = pressure_hpa(alt) + noise.baro_hpa * n[9]
    return (
        truth.time_us,
        fx + sa * n[0], fy + sa * n[1], fz + sa * n[2],
        gx + sg * n[3], gy + sg * n[4], gz + sg * n[5],
        mx + sm * n[6], my + sm * n[7], mz + sm * n[8],
        p, isa_altitude_m(p), isa_temperature_c(alt),
    )  # fmt: skip


def imu_baro(truth: Truth, origin: geo.Origin, noise: SensorNoise, rng) -> ImuBaro:
    """Accelerometer, gyroscope, magnetometer and barometer at the truth's time; rng a numpy
    Generator or a `NormalStream` (10 draws)."""
    v = imu_baro_values(truth, origin, noise, rng.standard_normal(10).tolist())
    return ImuBaro(v[0], np.array(v[1:4]), np.array(v[4:7]), np.array(v[7:10]), v[10], v[11], v[12])


class NormalStream:
    """The standard normal draws of a seeded numpy Generator, drawn `block` at a time and handed
    out in order: the same numbers as drawing each call's count from the generator directly
    (numpy fills an array draw by draw), at a fraction of the cost of one small draw per call."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        if block < 1:
            raise ValueError(f"block must be >= 1, got {block}")
        self.rng = rng
        self.block = block
        self._buf: list[float] = []
        self._next = 0

    def take(self, k: int) -> list[float]:
        """The next k draws as floats."""
        end = self._next + k
        if end > len(self._buf):
            self._buf = self._buf[self._next :] + self.rng.standard_normal(max(self.block, k)).tolist()
            self._next, end = 0, k
        out = self._buf[self._next : end]
        self._next = end
        return out

    def standard_normal(self, k: int) -> np.ndarray:
        """The next k draws as an array (numpy Generator's method, for one count)."""
        return np.array(self.take(k))


def gps_fix(truth: Truth, origin: geo.Origin, noise: SensorNoise, rng) -> GpsFix:
    """GPS position (through `bridge.geo`) and NED velocity at the truth's time; rng a numpy
    Generator or a `NormalStream` (6 draws)."""
    n = rng.standard_normal(6)
    sigma_p = np.array([noise.gps_horizontal_m, noise.gps_horizontal_m, noise.gps_vertical_m])
    p_ned = truth.p_ned_m + sigma_p * n[0:3]
    lat, lon, alt = geo.to_global(origin, *p_ned)
    return GpsFix(truth.time_us, lat, lon, alt, truth.v_ned_m_s + noise.gps_velocity_m_s * n[3:6])
