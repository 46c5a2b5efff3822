"""arsquad's physics for ArduCopter SITL over ArduPilot's JSON protocol (`--model JSON`).

ArduCopter sends one servo packet per physics frame to UDP 9002 (+ 10 * instance) and waits for
the reply (lockstep): this module answers each with one step of arsquad's dynamics
(`arsquad.sim.dynamics.step`, `motors` level) of 1/frame_rate s, and the new state as one JSON
line (gyro and specific force in body FRD, position and velocity in NED relative to home, the
attitude quaternion body FRD -> NED), converted only through `bridge.messages.truth_ned_frd`.

Pure parts (tested without sockets): servo packet parsing, ArduCopter's motor numbering matched to
the vehicle's rotor layout, PWM -> motor command, the reply encoding, the ArduPilot parameter
file derived from the vehicle. Stateful: `JsonPhysics` (vehicle state, frame bookkeeping, no
sockets). Shells: `JsonPhysicsServer` (one UDP socket) and `ArduCopterProcess` (starts the
`arducopter` binary in a temporary folder and stops it by its pid).

Facts used, from ArduPilot's source (libraries/SITL/SIM_JSON.cpp, AP_HAL_SITL/SITL_cmdline.cpp,
AP_Motors/AP_MotorsMatrix.cpp, AP_Motors_Thrust_Linearization.cpp):
- packets `<HHI16H` magic 18458, or `<HHI32H` magic 29569 with SERVO_32_ENABLE=1: magic,
  frame_rate (SIM_RATE_HZ), frame_count (+1 per frame, back to 0 when SITL restarts), pwm us;
  ArduCopter re-sends the same frame about every second while no reply comes;
- the JSON port is 9002 + 10 * instance (`-I N`);
- the reply parser is strstr/sscanf based: no space between `"key":` and its value, and the line
  must have a newline before and after it;
- motor i's PWM = MOT_PWM_MIN + (MOT_PWM_MAX - MOT_PWM_MIN) * actuator, actuator = SPIN_MIN +
  (SPIN_MAX - SPIN_MIN) * r, thrust = (1 - EXPO) r + EXPO r^2 (fractions of max thrust).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from arsquad.sim import dynamics, frames
from arsquad.sim.layout import S
from arsquad.sim.vehicle import VehicleParams
from bridge.endpoints import Endpoint
from bridge.messages import Truth, truth_ned_frd
from bridge.sitl.step_truth import StepTruth

# ---- servo packets (ArduPilot -> physics) ------------------------------------------------------
MAGIC_16 = 18458
MAGIC_32 = 29569
PACKET_16 = struct.Struct("<HHI16H")  # magic, frame_rate, frame_count, pwm[16]
PACKET_32 = struct.Struct("<HHI32H")
_MAGIC = struct.Struct("<H")

JSON_BASE_PORT = 9002  # + 10 * instance (SITL_cmdline.cpp: simulator_port_out += instance * 10)
MAVLINK_BASE_PORT = 5760  # SERIAL0, tcp:0:wait: SITL time does not start before a client connects
INSTANCE_PORT_STEP = 10


def json_port(instance: int) -> int:
    """The UDP port ArduCopter `-I instance` sends its servo packets to."""
    return JSON_BASE_PORT + INSTANCE_PORT_STEP * instance


def mavlink_port(instance: int) -> int:
    """ArduCopter's own MAVLink port (SERIAL0, TCP) for `-I instance`."""
    return MAVLINK_BASE_PORT + INSTANCE_PORT_STEP * instance


class ServoPacket(NamedTuple):  # (a tuple: made for every frame, cheaper than a frozen dataclass)
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]  # 16 or 32 channels; channel i is SERVO(i+1)


def parse_servo_packet(data: bytes) -> ServoPacket:
    """A servo packet from its bytes; ValueError naming what is wrong (short, bad magic)."""
    if len(data) < _MAGIC.size:
        raise ValueError(f"servo packet of {len(data)} bytes is too short for its magic")
    (magic,) = _MAGIC.unpack_from(data)
    if magic == MAGIC_16:
        layout = PACKET_16
    elif magic == MAGIC_32:
        layout = PACKET_32
    else:
        raise ValueError(f"servo packet magic {magic} is neither {MAGIC_16} (16 channels) nor {MAGIC_32} (32)")
    if len(data) != layout.size:
        raise ValueError(f"servo packet with magic {magic} has {len(data)} bytes, expected {layout.size}")
    fields = layout.unpack(data)
    if fields[1] == 0:
        raise ValueError("servo packet has frame_rate 0")
    return ServoPacket(frame_rate_hz=fields[1], frame_count=fields[2], pwm_us=fields[3:])


def encode_servo_packet(packet: ServoPacket) -> bytes:
    """The bytes ArduCopter sends for `packet` (16 or 32 channels); what a test client sends."""
    layout, magic = (PACKET_16, MAGIC_16) if len(packet.pwm_us) == 16 else (PACKET_32, MAGIC_32)
    return layout.pack(magic, packet.frame_rate_hz, packet.frame_count, *packet.pwm_us)


# ---- ArduCopter's motor numbering ---------------------------------------------------------------
# FRAME_CLASS 1 (quad): per FRAME_TYPE, motor 1..4 as (arm angle clockwise from the nose in degrees,
# prop spin +1 CCW / -1 CW seen from above), from AP_MotorsMatrix::setup_quad_matrix
QUAD_FRAME_CLASS = 1
QUAD_FRAMES: dict[int, tuple[str, tuple[tuple[float, int], ...]]] = {
    0: ("plus", ((90.0, 1), (-90.0, 1), (0.0, -1), (180.0, -1))),
    1: ("x", ((45.0, 1), (-135.0, 1), (-45.0, -1), (135.0, -1))),
    6: ("plus, reversed props", ((90.0, -1), (-90.0, -1), (0.0, 1), (180.0, 1))),
}
_ANGLE_TOLERANCE_DEG = 1.0


@dataclass(frozen=True)
class MotorMap:
    """ArduCopter's motors on the vehicle's rotors: motor i+1 (PWM channel i) drives rotor
    `rotor_of_motor[i]` of the vehicle file; PWM is linear in rotor speed between the ends."""

    frame_type: int
    rotor_of_motor: tuple[int, int, int, int]
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000

    def __post_init__(self) -> None:
        if sorted(self.rotor_of_motor) != [0, 1, 2, 3]:
            raise ValueError(f"rotor_of_motor {self.rotor_of_motor} is not a permutation of 0..3")
        if not 0 < self.pwm_min_us < self.pwm_max_us:
            raise ValueError(f"PWM range {self.pwm_min_us}..{self.pwm_max_us} us is empty")


def rotor_angle_deg(x_flu_m: float, y_flu_m: float) -> float:
    """A rotor's arm angle as ArduPilot states it: degrees clockwise from the nose (FRD yaw)."""
    return math.degrees(math.atan2(-y_flu_m, x_flu_m))


def _same_angle(a_deg: float, b_deg: float) -> bool:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0) < _ANGLE_TOLERANCE_DEG


def motor_map(params: VehicleParams, pwm_min_us: int = 1000, pwm_max_us: int = 2000) -> MotorMap:
    """The ArduCopter quad frame whose motor positions and prop directions are the vehicle's
    (X, +, or + with reversed props), and which rotor each of its motors is; ValueError if none."""
    rotors = [(rotor_angle_deg(x, y), spin) for (x, y), spin in zip(params.rotor_positions_flu_m, params.rotor_spin)]
    for frame_type, (_, motors) in QUAD_FRAMES.items():
        order = []
        for angle, spin in motors:
            hits = [j for j, (a, s) in enumerate(rotors) if _same_angle(a, angle) and s == spin]
            if len(hits) != 1:
                break
            order.append(hits[0])
        else:
            return MotorMap(frame_type, tuple(order), pwm_min_us, pwm_max_us)
    layout = ", ".join(f"{a:.0f} deg {'CCW' if s > 0 else 'CW'}" for a, s in rotors)
    known = "; ".join(f"FRAME_TYPE {t} ({name})" for t, (name, _) in QUAD_FRAMES.items())
    raise ValueError(f"vehicle {params.name!r} rotors ({layout}) match no ArduCopter quad frame ({known})")


def pwm_to_motor_command(pwm_us, mapping: MotorMap, out: np.ndarray | None = None) -> np.ndarray:
    """(4,) motor commands in the vehicle's rotor order (fraction of max rotor speed, 0..1) from
    ArduCopter's PWM channels 1..4 (an ESC: rotor speed linear in PWM between MOT_PWM_MIN/MAX),
    written into `out` when given."""
    low, span = mapping.pwm_min_us, mapping.pwm_max_us - mapping.pwm_min_us
    command = np.empty(4) if out is None else out
    for motor, rotor in enumerate(mapping.rotor_of_motor):  # 4 Python floats: cheaper than numpy
        command[rotor] = min(max((pwm_us[motor] - low) / span, 0.0), 1.0)
    return command


def arducopter_motor_factors(frame_type: int) -> np.ndarray:
    """(4, 3) ArduCopter's roll, pitch, yaw factors of motors 1..4, normalised as AP_MotorsMatrix
    does (each axis scaled to a largest magnitude of 0.5): a motor's thrust (fraction of its max)
    changes by factor * the rate controller's output on that axis."""
    _, motors = QUAD_FRAMES[frame_type]
    f = np.array([[math.cos(math.radians(a + 90.0)), math.cos(math.radians(a)), float(s)] for a, s in motors])
    f[np.abs(f) < 1e-6] = 0.0
    return 0.5 * f / np.abs(f).max(axis=0)


def rate_effectiveness_frd(params: VehicleParams, mapping: MotorMap) -> np.ndarray:
    """(3, 3) angular acceleration of the vehicle (rad/s^2, FRD roll, pitch, yaw; rows) per unit
    of ArduCopter's roll, pitch, yaw output (columns), through the motor map and the vehicle's
    allocation. Diagonal and positive when the numbering and prop directions are right."""
    factors = arducopter_motor_factors(mapping.frame_type)  # motor order
    thrust_n = np.zeros((4, 3))
    thrust_n[list(mapping.rotor_of_motor)] = factors * params.max_rotor_thrust_n  # rotor order
    torque_flu = params.allocation_matrix[1:] @ thrust_n  # (3 torque axes, 3 inputs)
    torque_frd = frames.flu_to_frd(torque_flu.T).T  # a body vector per input column
    return torque_frd / np.asarray(params.inertia_kg_m2)[:, None]


# ---- the parameter file -----------------------------------------------------------------------
PARAMS_DIR = Path(__file__).resolve().parent / "ardupilot_params"


def ardupilot_parameters(params: VehicleParams) -> dict[str, float]:
    """ArduCopter parameters that make it fly this vehicle on arsquad's physics, derived from the
    vehicle file (loaded after ArduPilot's copter.parm, whose values they replace)."""
    mapping = motor_map(params)
    effect = np.diag(rate_effectiveness_frd(params, mapping))  # rad/s^2 per unit output
    rc = params.rate_controller
    out: dict[str, float] = {
        "FRAME_CLASS": QUAD_FRAME_CLASS,
        "FRAME_TYPE": mapping.frame_type,
        "MOT_PWM_MIN": mapping.pwm_min_us,
        "MOT_PWM_MAX": mapping.pwm_max_us,
        # our motors: rotor speed linear in PWM from zero, thrust = k w^2, i.e. thrust fraction =
        # actuator^2, which is ArduPilot's curve with EXPO 1 over SPIN_MIN 0 .. SPIN_MAX 1
        "MOT_SPIN_ARM": 0.0,
        "MOT_SPIN_MIN": 0.0,
        "MOT_SPIN_MAX": 1.0,
        "MOT_THST_EXPO": 1.0,
        # hover thrust fraction = hover command^2 = 1 / thrust-to-weight; fixed, not learnt
        "MOT_THST_HOVER": round(params.hover_collective_thrust, 4),
        "MOT_HOVER_LEARN": 0,
        # no battery sag in our motors: no voltage compensation
        "MOT_BAT_VOLT_MAX": 0.0,
        "MOT_BAT_VOLT_MIN": 0.0,
    }
    # ArduCopter's rate PID output is a motor-thrust fraction: divide the vehicle's rate gains
    # (rad/s^2 per rad/s, per rad, per rad/s^2) by what one unit of output does to that axis
    for axis, name in enumerate(("RLL", "PIT", "YAW")):
        out[f"ATC_RAT_{name}_P"] = round(rc.p_per_s[axis] / effect[axis], 5)
        out[f"ATC_RAT_{name}_I"] = round(rc.i_per_s2[axis] / effect[axis], 5)
        out[f"ATC_RAT_{name}_D"] = round(rc.d[axis] / effect[axis], 6)
    return out


def parameter_file_text(params: VehicleParams) -> str:
    """The ArduPilot parameter file (NAME VALUE lines) for this vehicle, with a header comment."""
    lines = [
        f"# ArduCopter parameters for arsquad's {params.name!r} vehicle on arsquad's physics (JSON SITL).",
        "# Generated from the vehicle file by bridge/sitl/ardupilot.py (parameter_file_text); load after",
        "# ArduPilot's copter.parm. Regenerate: arsquad sitl ardupilot --vehicle NAME --print-params",
    ]
    for name, value in ardupilot_parameters(params).items():
        lines.append(f"{name} {value:g}" if isinstance(value, float) else f"{name} {value}")
    return "\n".join(lines) + "\n"


# ---- state replies (physics -> ArduPilot) -------------------------------------------------------
_REPLY = (  # %-formatting: the same digits as str.format's, in less time
    '\n{"timestamp":%.9f,"imu":{"gyro":[%.9g,%.9g,%.9g],"accel_body":[%.9g,%.9g,%.9g]},'
    '"position":[%.9g,%.9g,%.9g],"velocity":[%.9g,%.9g,%.9g],"quaternion":[%.9g,%.9g,%.9g,%.9g]}\n'
)


def encode_state_reply(time_s: float, truth, home_ned_m=(0.0, 0.0, 0.0)) -> bytes:
    """One JSON line (newline before and after, no spaces): timestamp s, imu.gyro rad/s and
    imu.accel_body (specific force) m/s^2 in body FRD, position m (NED, relative to home),
    velocity m/s NED, quaternion wxyz body FRD -> NED; `truth` a `Truth` or a `StepTruth`
    (the same values), the text from one format string."""
    (n, e, d), (hn, he, hd) = truth.p_ned_m, home_ned_m
    return (_REPLY % (
        time_s, *truth.rates_frd_rad_s, *truth.specific_force_frd_m_s2, n - hn, e - he, d - hd, *truth.v_ned_m_s, *truth.q_ned_frd
    )).encode()


# ---- the physics (stateful, no sockets) --------------------------------------------------------
class JsonPhysics:
    """The vehicle ArduCopter flies: steps once per new frame, answers repeats without stepping,
    and starts again on the ground when frame_count goes back (a SITL restart)."""

    def __init__(self, params: VehicleParams, mapping: MotorMap | None = None) -> None:
        self.params = params
        self.mapping = mapping or motor_map(params)
        self.frames = 0  # frames stepped since start (over restarts)
        self.elapsed_s = 0.0  # simulated seconds stepped since start (over restarts)
        self.restarts = 0
        self.reset()

    def reset(self) -> None:
        """Back on the ground at home, level, rotors still; simulated time 0."""
        self.state = dynamics.make_state(1)
        self.time_s = 0.0
        self.accel_enu_m_s2 = (0.0, 0.0, 0.0)  # over the last step, ENU m/s^2
        self.last_frame_count: int | None = None
        self._last_reply = b""

    @property
    def state(self) -> np.ndarray:
        """The vehicle's state row (1, S.SIZE), advanced in place by each new frame."""
        return self._stepper.state

    @state.setter
    def state(self, state: np.ndarray) -> None:
        self._stepper = dynamics.InPlaceStepper(np.array(state, dtype=np.float64, order="C"), self.params, "motors")

    def answer(self, packet: ServoPacket) -> bytes:
        """The reply to one servo packet (lockstep: one physics step per new frame_count)."""
        if self.last_frame_count is not None:
            if packet.frame_count == self.last_frame_count:
                return self._last_reply  # a re-sent frame: the same answer, time stands still
            if packet.frame_count < self.last_frame_count:
                self.restarts += 1
                self.reset()
        dt_s = 1.0 / packet.frame_rate_hz
        pwm_to_motor_command(packet.pwm_us, self.mapping, self._stepper.command[0])
        v0 = self.state[0, S.VEL].tolist()
        self._stepper.advance(dt_s)  # dynamics.step's kernel, in place
        v1 = self.state[0, S.VEL].tolist()
        self.accel_enu_m_s2 = ((v1[0] - v0[0]) / dt_s, (v1[1] - v0[1]) / dt_s, (v1[2] - v0[2]) / dt_s)  # m/s^2, floats
        self.time_s += dt_s
        self.elapsed_s += dt_s
        self.frames += 1
        self.last_frame_count = packet.frame_count
        self._last_reply = encode_state_reply(self.time_s, self.step_truth())
        return self._last_reply

    def truth(self) -> Truth:
        """The state in NED/FRD (the one conversion, bridge.messages.truth_ned_frd)."""
        p = self.params
        return truth_ned_frd(
            round(self.time_s * 1e6), self.state[0], self.accel_enu_m_s2, p.gravity_m_s2, p.max_rotor_speed_rad_s
        )

    def step_truth(self) -> StepTruth:
        """`truth()` in floats (bridge.sitl.step_truth: the same values), what each reply reads."""
        return StepTruth(round(self.time_s * 1e6), self.state[0], self.accel_enu_m_s2, self.params.gravity_m_s2)


# ---- the UDP server (thin shell) ---------------------------------------------------------------
class JsonPhysicsServer:
    """One UDP socket on 127.0.0.1:port answering servo packets with `physics`, to the address each
    came from. The constructor opens nothing; `open()` binds."""

    def __init__(self, physics: JsonPhysics, port: int, host: str = "127.0.0.1") -> None:
        self.physics = physics
        self.host = host
        self.port = port
        self.sock: socket.socket | None = None
        self.packets = 0
        self.bad_packets = 0
        self.first_packet_wall_s: float | None = None
        self.last_error = ""
        self._stopping = False

    def stop(self) -> None:
        """Make `serve` return within its poll period (from another thread or a signal handler)."""
        self._stopping = True

    def open(self) -> "JsonPhysicsServer":
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.host, self.port))
        return self

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def __enter__(self) -> "JsonPhysicsServer":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def serve(
        self, until_wall_s: float | None = None, on_first_packet=None, poll_s: float = 0.2, until_sim_s: float | None = None
    ) -> None:
        """Answer packets until the wall clock (time.monotonic) passes until_wall_s, the physics has
        stepped until_sim_s simulated seconds (over restarts), or stop() (None: no such limit)."""
        sock = self.sock
        assert sock is not None, "open() first"
        # a blocking recvfrom bounded by the kernel (SO_RCVTIMEO): one system call a packet, no poll()
        sock.setblocking(True)
        wait_s = max(poll_s, 1e-3)  # (a zero SO_RCVTIMEO would wait for ever)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", int(wait_s), int(wait_s % 1 * 1e6)))
        recv, send, answer, parse = sock.recvfrom, sock.sendto, self.physics.answer, parse_servo_packet
        physics = self.physics
        sim_limit = math.inf if until_sim_s is None else until_sim_s
        while (until_wall_s is None or time.monotonic() < until_wall_s) and not self._stopping and physics.elapsed_s < sim_limit:
            try:
                data, peer = recv(512)
            except (BlockingIOError, TimeoutError):  # nothing within poll_s
                continue
            try:
                packet = parse(data)
            except ValueError as e:
                self.bad_packets += 1
                self.last_error = str(e)
                continue
            if self.first_packet_wall_s is None:
                self.first_packet_wall_s = time.monotonic()
                if on_first_packet is not None:
                    on_first_packet(packet, peer)
            self.packets += 1
            send(answer(packet), peer)


# ---- ArduCopter itself (thin shell) -------------------------------------------------------------
SERIAL_PORTS_FOR_MAVLINK = (1, 2)  # SITL's SERIAL1/2 speak MAVLink 2 by default (3 and up: GPS ...)
# ArduPilot's SITL home (lat, lon deg), but 1 m above sea level: its air-density thrust compensation
# is then 1.0001, as good as our physics' altitude-free air (at its default 584 m it would scale
# thrust by 1.06); not 0 m, which AP_Baro takes for "no field elevation" and re-sets every second
DEFAULT_HOME = (-35.363262, 149.165237, 1.0, 0.0)


def home_argument(home=DEFAULT_HOME) -> str:
    """ArduPilot's --home value: lat,lon (deg),alt (m AMSL),heading (deg), digits kept."""
    return ",".join(repr(float(v)) for v in home)


def arducopter_command(
    binary: Path,
    defaults: list[Path],
    instance: int,
    speedup: float,
    mavlink: list[Endpoint] = (),
    home=DEFAULT_HOME,
) -> list[str]:
    """The command line that starts ArduCopter on JSON physics at 127.0.0.1:json_port(instance)."""
    if instance < 0:
        raise ValueError(f"ArduCopter instance must be >= 0, got {instance}")
    if speedup <= 0:
        raise ValueError(f"--speedup must be > 0, got {speedup}")
    if len(mavlink) > len(SERIAL_PORTS_FOR_MAVLINK):
        raise ValueError(f"at most {len(SERIAL_PORTS_FOR_MAVLINK)} --mavlink outputs (SITL's SERIAL1 and SERIAL2)")
    cmd = [
        str(binary),
        "--model", "JSON:127.0.0.1",
        "--speedup", f"{speedup:g}",
        "-I", str(instance),
        "--defaults", ",".join(str(p) for p in defaults),
        "--home", home_argument(home),
        "-w",
    ]  # fmt: skip
    for serial, endpoint in zip(SERIAL_PORTS_FOR_MAVLINK, mavlink):
        if endpoint.kind != "udpout":
            raise ValueError(f"--mavlink {endpoint.url}: ArduCopter sends UDP to an address; use udpout:HOST:PORT")
        cmd += [f"--serial{serial}", f"udpclient:{endpoint.host}:{endpoint.port}"]
    return cmd


def check_arducopter(binary) -> Path:
    """The binary as a Path if it is an executable file with ArduPilot's copter.parm beside it;
    ValueError saying which is missing."""
    binary = Path(binary)
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise ValueError(f"{binary} is not an executable file (the arducopter SITL binary)")
    if not (binary.parent / "copter.parm").is_file():
        raise ValueError(f"{binary.parent / 'copter.parm'} not found: ArduPilot's copter.parm must lie beside the binary")
    return binary


class ArduCopterProcess:
    """ArduCopter SITL in a fresh temporary folder (its eeprom, logs and our parameter file), its
    output in arducopter.log there; stopped by its pid (SIGTERM, then SIGKILL) and the folder
    removed on exit."""

    def __init__(
        self,
        binary: Path,
        params: VehicleParams,
        instance: int,
        speedup: float,
        mavlink: list[Endpoint] = (),
        home=DEFAULT_HOME,
        extra_params: dict[str, float] | None = None,
    ) -> None:
        self.binary = Path(binary)
        self.extra_params = dict(extra_params or {})  # loaded last, after the vehicle's file
        self.params = params
        self.instance = instance
        self.speedup = speedup
        self.mavlink = list(mavlink)
        self.home = home
        self.folder: Path | None = None
        self.proc: subprocess.Popen | None = None

    @property
    def log_path(self) -> Path:
        assert self.folder is not None
        return self.folder / "arducopter.log"

    def start(self) -> "ArduCopterProcess":
        copter_parm = check_arducopter(self.binary).parent / "copter.parm"
        self.folder = Path(tempfile.mkdtemp(prefix=f"arsquad-arducopter-{self.instance}-"))
        ours = self.folder / f"{self.params.name}.parm"
        ours.write_text(parameter_file_text(self.params))
        defaults = [copter_parm, ours]
        if self.extra_params:
            defaults.append(self.folder / "extra.parm")
            defaults[-1].write_text("".join(f"{name} {float(value)!r}\n" for name, value in self.extra_params.items()))
        cmd = arducopter_command(self.binary, defaults, self.instance, self.speedup, self.mavlink, self.home)
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(cmd, cwd=self.folder, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, n_lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n_lines:])
        except (OSError, AssertionError):
            return ""

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM to its pid, SIGKILL after timeout_s; the folder removed. Its exit code."""
        code = None
        if self.proc is not None:
            if self.proc.poll() is None:
                os.kill(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    os.kill(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(timeout_s)
            code = self.proc.returncode
            self.proc = None
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None
        return code

    def __enter__(self) -> "ArduCopterProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
