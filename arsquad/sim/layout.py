"""Named slices of the packed arrays the dynamics kernel works on (STYLE.md 4: no magic offsets).

State (one row per environment), world ENU, body FLU, SI units:
  position_enu_m (3), velocity_enu_m_s (3), quaternion_wxyz body->world (4),
  body_rates_flu_rad_s (3), rotor_speeds_rad_s (4),
  rate_integral_rad (3) and prev_body_rates_flu_rad_s (3): the rate controller's memory,
  crashed (1): latched 1.0 once the vehicle hit the ground too hard or upside down.
"""

from __future__ import annotations


class S:
    """Column indices of the state array (N, S.SIZE)."""

    POS = slice(0, 3)
    VEL = slice(3, 6)
    QUAT = slice(6, 10)
    RATES = slice(10, 13)
    ROTORS = slice(13, 17)
    RATE_INT = slice(17, 20)
    PREV_RATES = slice(20, 23)
    CRASHED = 23
    SIZE = 24
    # integer starts, for the compiled kernel (numba reads module-level ints as constants)
    POS0, VEL0, QUAT0, RATES0, ROTORS0, RATE_INT0, PREV_RATES0 = 0, 3, 6, 10, 13, 17, 20
    N_CONTINUOUS = 17  # position .. rotor speeds: what the integrator advances


class C:
    """Column indices of the command array (N, 4) for each control level.

    motors: four motor commands in [0, 1], fraction of max rotor speed.
    ctbr: collective thrust in [0, 1] (fraction of four rotors' max static thrust), then body
    rates roll, pitch, yaw in rad/s (FLU).
    """

    MOTORS = slice(0, 4)
    THRUST = 0
    RATES = slice(1, 4)
    SIZE = 4


MOTORS = 0  # control level ids passed to the kernel
CTBR = 1
CONTROL_LEVELS = {"motors": MOTORS, "ctbr": CTBR}


class P:
    """Indices into VehicleParams.kernel_array."""

    MASS = 0
    GRAVITY = 1
    INERTIA = slice(2, 5)
    ROTOR_X = slice(5, 9)
    ROTOR_Y = slice(9, 13)
    ROTOR_SPIN = slice(13, 17)
    ADVANCE_RATIO_MODEL = 17
    K_THRUST = 18
    PROP_D = 19
    CT_POLY = slice(20, 23)
    RHO = 23
    K_YAW = 24
    W_MAX = 25
    TAU_UP = 26
    TAU_DOWN = 27
    DRAG = slice(28, 31)  # 0.5 rho C_d A per body axis
    CRASH_SPEED = 31
    RATE_P = slice(32, 35)
    RATE_I = slice(35, 38)
    RATE_D = slice(38, 41)
    RATE_I_LIMIT = 41
    MAX_RATE = slice(42, 45)
    T_MAX_TOTAL = 45
    MIXER = slice(46, 62)  # 4x4 row-major
    # what the episode's world does to this vehicle (tasks.config.DomainRandomization); the
    # defaults leave the nominal vehicle exactly as it was
    WIND = slice(62, 65)  # air velocity, ENU m/s: body drag acts on airspeed = velocity - wind
    THRUST_SCALE = 65  # true rotor thrust / the thrust the mixer assumes (1: nominal)
    CTRL_INERTIA = slice(66, 69)  # the inertia the rate controller's mixer assumes (nominal)
    SIZE = 69
    # integer starts for the kernel
    INERTIA0, ROTOR_X0, ROTOR_Y0, ROTOR_SPIN0 = 2, 5, 9, 13
    CT_POLY0, DRAG0, RATE_P0, RATE_I0, RATE_D0, MAX_RATE0, MIXER0 = 20, 28, 32, 35, 38, 42, 46
    WIND0, CTRL_INERTIA0 = 62, 66
