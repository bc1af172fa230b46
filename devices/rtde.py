"""Universal Robots' RTDE protocol (Real-Time Data Exchange, TCP 30004) and a simulated
controller that speaks it on loopback, as :class:`.netft.SimNetFT` does for the Net F/T box.

The codecs follow UR's published RTDE guide, protocol version 2: every package is a 3-byte
header (``uint16`` size including the header, ``uint8`` type) and a big-endian payload;
outputs are set up with a frequency and a comma-separated list of variable names, answered
with a recipe id and the variables' types (``NOT_FOUND`` for a name the controller does not
know); inputs likewise (``IN_USE`` for a variable another client already writes); start and
pause answer with ``uint8`` accepted; data packages are the recipe id and the fields packed in
the recipe's order.

:class:`SimURController` is what ur_rtde (``pip install "forcelfd[ur]"``) talks to in the
tests: the RTDE server (output recipes streamed at up to 500 Hz, input recipes written into
its registers), the dashboard server (29999, the text commands ur_rtde's control interface
sends) and the primary / secondary script ports (30001-30003) that receive URScript.  It
cannot run URScript: a script received that is ur_rtde's control script (``def rtde_control``)
is emulated by :class:`ControlScriptEmulator`, which follows that script's register
handshake (command in input integer register 0 + offset, arguments in the double registers,
ready / done in output integer register 0), for the commands forcelfd uses (servoJ, speedJ,
servoStop, speedStop, stopJ, stopScript); any other command is acknowledged and ignored.
The joints are a kinematic model: they follow a servoJ target (or a speedJ velocity) within the
joint speed limits, one controller step at a time (8 ms on a CB3, the default; 2 ms with an
e-series ``version``).
"""

from __future__ import annotations

import re
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from forcelfd.errors import ProtocolError

RTDE_PORT, DASHBOARD_PORT, PRIMARY_PORT, SECONDARY_PORT, REALTIME_PORT = 30004, 29999, 30001, 30002, 30003
PROTOCOL_VERSION = 2
# package types (the guide's ASCII letters)
REQUEST_PROTOCOL_VERSION, GET_URCONTROL_VERSION, TEXT_MESSAGE, DATA_PACKAGE = 86, 118, 77, 85
SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE = 79, 73, 83, 80
_HEADER = struct.Struct(">HB")
HEADER_SIZE = _HEADER.size

# the RTDE field types and their big-endian layouts
TYPE_FORMATS = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
                "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}


def _variables() -> tuple[dict[str, str], dict[str, str]]:
    """(outputs, inputs): name -> type, from the guide's tables (the e-series controller's)."""
    v6 = ("target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_current "
          "joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force target_TCP_pose "
          "target_TCP_speed joint_temperatures actual_joint_voltage ft_raw_wrench payload_inertia "
          "actual_current_as_torque actual_current_window")
    d = ("timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
         "actual_robot_voltage actual_robot_current standard_analog_input0 standard_analog_input1 "
         "standard_analog_output0 standard_analog_output1 io_current euromap67_24V_voltage euromap67_24V_current "
         "tool_analog_input0 tool_analog_input1 tool_output_current tool_temperature tcp_force_scalar payload "
         "joint_position_deviation_ratio collision_detection_ratio")
    u32 = ("runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits "
           "euromap67_output_bits tool_mode tool_analog_input_types output_bit_registers0_to_31 "
           "output_bit_registers32_to_63 input_bit_registers0_to_31 input_bit_registers32_to_63 "
           "script_control_line speed_slider_mask")
    out: dict[str, str] = {}
    out.update({n: "VECTOR6D" for n in v6.split()})
    out.update({n: "DOUBLE" for n in d.split()})
    out.update({n: "UINT32" for n in u32.split()})
    out.update({n: "INT32" for n in "robot_mode safety_mode safety_status tool_output_voltage".split()})
    out.update({n: "UINT64" for n in "actual_digital_input_bits actual_digital_output_bits".split()})
    out.update({n: "VECTOR3D" for n in "actual_tool_accelerometer elbow_position elbow_velocity payload_cog".split()})
    out.update({n: "UINT8" for n in "tool_output_mode tool_digital_output0_mode tool_digital_output1_mode".split()})
    out["joint_mode"] = "VECTOR6INT32"
    for i in range(48):
        for kind, t in (("int", "INT32"), ("double", "DOUBLE")):
            out[f"output_{kind}_register_{i}"] = out[f"input_{kind}_register_{i}"] = t
    for i in range(64, 128):
        out[f"output_bit_register_{i}"] = out[f"input_bit_register_{i}"] = "BOOL"
    inp = {n: "UINT8" for n in ("standard_digital_output_mask standard_digital_output configurable_digital_output_mask "
                               "configurable_digital_output tool_digital_output_mask tool_digital_output "
                               "standard_analog_output_mask standard_analog_output_type").split()}
    inp.update(speed_slider_mask="UINT32", speed_slider_fraction="DOUBLE", standard_analog_output_0="DOUBLE",
               standard_analog_output_1="DOUBLE", input_bit_registers0_to_31="UINT32",
               input_bit_registers32_to_63="UINT32", external_force_torque="VECTOR6D")
    for i in range(48):
        inp[f"input_int_register_{i}"], inp[f"input_double_register_{i}"] = "INT32", "DOUBLE"
    for i in range(64, 128):
        inp[f"input_bit_register_{i}"] = "BOOL"
    return out, inp


OUTPUT_TYPES, INPUT_TYPES = _variables()


# --- codecs (pure functions) --------------------------------------------------------------
def encode_package(ptype: int, payload: bytes = b"") -> bytes:
    return _HEADER.pack(HEADER_SIZE + len(payload), ptype) + payload


def decode_header(data: bytes) -> tuple[int, int]:
    """(size including the header, type)."""
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"RTDE header of {len(data)} bytes, expected {HEADER_SIZE}")
    size, ptype = _HEADER.unpack_from(data)
    if size < HEADER_SIZE:
        raise ProtocolError(f"RTDE package size {size} is smaller than its header")
    return size, ptype


def recipe_struct(types: list[str]) -> struct.Struct:
    """The big-endian layout of a recipe's fields (after its id byte)."""
    try:
        return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in types))
    except KeyError as err:
        raise ProtocolError(f"RTDE recipe with an unknown type {err.args[0]!r}") from None


def pack_fields(types: list[str], values: list) -> bytes:
    """A data package's fields: ``values[i]`` a number, or a sequence for the vector types."""
    flat = []
    for t, v in zip(types, values):
        flat.extend(v if t.startswith("VECTOR") else [v])
    return recipe_struct(types).pack(*flat)


def unpack_fields(types: list[str], data: bytes) -> list:
    flat = list(recipe_struct(types).unpack(data))
    out = []
    for t in types:
        n = 6 if t.startswith("VECTOR6") else 3 if t == "VECTOR3D" else 1
        out.append(flat[:n] if n > 1 else flat[0])
        del flat[:n]
    return out


def text_message(message: str, source: str = "forcelfd-sim", level: int = 1) -> bytes:
    """An RTDE text message (protocol 2: message, source, warning level)."""
    m, s = message.encode()[:255], source.encode()[:255]
    return encode_package(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


# --- the simulated controller --------------------------------------------------------------
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2  # runtime_state
ROBOT_MODE_RUNNING, SAFETY_MODE_NORMAL = 7, 1
# robot_status_bits: power on, program running; safety_status_bits: normal mode
STATUS_POWER_ON, STATUS_PROGRAM_RUNNING = 0x1, 0x2
SAFETY_BIT_NORMAL = 0x1


@dataclass
class _Recipe:
    rid: int
    names: list[str]
    types: list[str]
    every: int = 1  # output recipes: one package every ``every`` controller steps


class _Client:
    """One RTDE connection: its buffer, its recipes, whether it is started."""

    def __init__(self, sock: socket.socket):
        self.sock, self.buf = sock, b""
        self.version = 1
        self.outputs: _Recipe | None = None
        self.inputs: dict[int, _Recipe] = {}
        self.started = False


class SimURController:
    """A simulated UR controller on ``host`` (a loopback address; ur_rtde has fixed ports, so
    tests run controllers side by side on 127.0.0.x).  Its joints start at ``q0`` (6,) rad and
    move within ``dq_max`` (6,) rad/s; ``wrench_source()`` -> (6,) N, N m is its
    ``actual_TCP_force``.  ``version``: the controller's (major, minor, bugfix, build; the default
    a CB3's, 125 Hz; 5 and above an e-series, 500 Hz); ``robot_model``: what the dashboard's
    ``get robot model`` answers.  ``remote_control``: what the dashboard's ``is in remote control`` answers.
    ``wrench_tcp``: a constant ``actual_TCP_force`` instead of ``wrench_source``.

    ``start()`` / ``close()`` or a context manager; ``requests`` lists every RTDE package type
    received, ``dashboard`` every dashboard command, ``scripts`` every URScript received,
    ``script_commands`` every command the emulated control script processed."""

    def __init__(self, host: str = "127.0.0.1", q0=None, dq_max=None, wrench_source: Callable | None = None,
                 version=(3, 15, 7, 106331), robot_model: str = "UR5", remote_control: bool = True, wrench_tcp=None,
                 rtde_port: int = RTDE_PORT, dashboard_port: int = DASHBOARD_PORT,
                 script_ports=(PRIMARY_PORT, SECONDARY_PORT, REALTIME_PORT)):
        self.host, self.version, self.remote_control = host, tuple(version), remote_control
        self.robot_model = robot_model
        self.step_s = 0.002 if self.version[0] >= 5 else 0.008  # an e-series' 500 Hz, a CB3's 125 Hz
        self.q = np.array(q0 if q0 is not None else [0.0, -1.57, 1.57, -1.57, -1.57, 0.0], dtype=float)
        self.dq = np.zeros(6)
        self.dq_max = np.array(dq_max if dq_max is not None else [3.14] * 6, dtype=float)
        if wrench_tcp is not None:
            w = np.array(wrench_tcp, dtype=float)
            wrench_source = lambda: w  # noqa: E731
        self.wrench_source = wrench_source or (lambda: np.zeros(6))
        self.registers: dict[str, object] = {n: (0.0 if t == "DOUBLE" else 0) for n, t in INPUT_TYPES.items()
                                             if "register" in n}
        self.registers.update({n: (0.0 if t == "DOUBLE" else 0) for n, t in OUTPUT_TYPES.items()
                               if n.startswith("output_") and "register" in n})
        self.runtime_state = RUNTIME_STOPPED
        self.script: ControlScriptEmulator | None = None
        self.requests: list[int] = []
        self.dashboard: list[str] = []
        self.scripts: list[str] = []
        self.script_commands: list[int] = []
        self.steps = 0
        self._lock = threading.Lock()
        self._sel = selectors.DefaultSelector()
        self._listeners: list[socket.socket] = []
        self._clients: dict[socket.socket, object] = {}
        for port, kind in [(rtde_port, "rtde"), (dashboard_port, "dashboard"), *[(p, "script") for p in script_ports]]:
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                ls.bind((host, port))
            except OSError:
                ls.close()
                self._close_listeners()
                raise
            ls.listen(4)
            ls.setblocking(False)
            self._sel.register(ls, selectors.EVENT_READ, ("listen", kind))
            self._listeners.append(ls)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- lifecycle -------------------------------------------------------------------
    def start(self) -> "SimURController":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim-ur", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        for s in list(self._clients):
            self._drop(s)
        self._close_listeners()
        self._sel.close()

    def _close_listeners(self) -> None:
        for ls in self._listeners:
            ls.close()
        self._listeners = []

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False

    # --- state as the RTDE variables read it ------------------------------------------
    def output(self, name: str, state: dict | None = None):
        """The value of the output variable ``name`` now (registers, joints, status);
        ``state``: :meth:`_state` of this step (computed when None)."""
        if name in self.registers:
            return self.registers[name]
        state = self._state() if state is None else state
        if name in state:
            return state[name]
        t = OUTPUT_TYPES[name]
        return [0] * 6 if t.startswith("VECTOR6") else [0.0] * 3 if t == "VECTOR3D" else (0.0 if t == "DOUBLE" else 0)

    def _state(self) -> dict:
        running = self.runtime_state == RUNTIME_PLAYING
        return {
            "timestamp": self.steps * self.step_s, "actual_q": self.q.tolist(), "actual_qd": self.dq.tolist(),
            "target_q": self.q.tolist(), "target_qd": self.dq.tolist(),
            "actual_TCP_force": [float(x) for x in self.wrench_source()],
            "robot_mode": ROBOT_MODE_RUNNING, "safety_mode": SAFETY_MODE_NORMAL, "safety_status": SAFETY_MODE_NORMAL,
            "runtime_state": self.runtime_state, "speed_scaling": 1.0, "target_speed_fraction": 1.0,
            "robot_status_bits": STATUS_POWER_ON | (STATUS_PROGRAM_RUNNING if running else 0),
            "safety_status_bits": SAFETY_BIT_NORMAL, "joint_mode": [255] * 6,
        }

    # --- the controller's thread -----------------------------------------------------
    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            for key, _ in self._sel.select(max(0.0, next_t - time.monotonic())):
                self._ready(key)
            now = time.monotonic()
            if now >= next_t:
                with self._lock:
                    self._step()
                next_t += self.step_s
                if next_t < now - 10 * self.step_s:  # fell behind (a busy host): no burst
                    next_t = now

    def _ready(self, key) -> None:
        role = key.data
        if role[0] == "listen":
            try:
                s, _ = key.fileobj.accept()
            except OSError:
                return
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            state = _Client(s) if role[1] == "rtde" else [role[1], b""]
            self._clients[s] = state
            self._sel.register(s, selectors.EVENT_READ, ("conn",))
            if role[1] == "dashboard":
                self._send(s, b"Connected: Universal Robots Dashboard Server\n")
            return
        s = key.fileobj
        try:
            data = s.recv(65536)
        except OSError:
            data = b""
        if not data:
            state = self._clients.get(s)
            if isinstance(state, list) and state[0] == "script" and state[1]:
                with self._lock:
                    self._script(state[1].decode(errors="replace"))
            self._drop(s)
            return
        state = self._clients[s]
        with self._lock:
            if isinstance(state, _Client):
                state.buf += data
                self._rtde(state)
            elif state[0] == "dashboard":
                state[1] += data
                *lines, state[1] = state[1].split(b"\n")
                for line in lines:
                    self._send(s, (self._dashboard(line.decode(errors="replace").strip()) + "\n").encode())
            else:
                state[1] += data
                # a script is complete at its last top-level "end" line (the sender keeps the socket open)
                text = state[1].decode(errors="replace")
                if text.rstrip().endswith("end") and text.lstrip().startswith("def "):
                    state[1] = b""
                    self._script(text)

    def _drop(self, s: socket.socket) -> None:
        self._clients.pop(s, None)
        try:
            self._sel.unregister(s)
        except (KeyError, ValueError):
            pass
        s.close()

    def _send(self, s: socket.socket, data: bytes) -> bool:
        try:
            s.sendall(data)
            return True
        except OSError:
            self._drop(s)
            return False

    # --- RTDE ------------------------------------------------------------------------
    def _rtde(self, c: _Client) -> None:
        while len(c.buf) >= HEADER_SIZE:
            size, ptype = decode_header(c.buf)
            if len(c.buf) < size:
                return
            payload, c.buf = c.buf[HEADER_SIZE:size], c.buf[size:]
            self.requests.append(ptype)
            reply = self._answer(c, ptype, payload)
            if reply is not None and not self._send(c.sock, reply):
                return

    def _answer(self, c: _Client, ptype: int, payload: bytes) -> bytes | None:
        if ptype == REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                c.version = version
            return encode_package(ptype, bytes([ok]))
        if ptype == GET_URCONTROL_VERSION:
            return encode_package(ptype, struct.pack(">IIII", *self.version))
        if ptype == SETUP_OUTPUTS:
            freq = 125.0
            if c.version >= 2:
                (freq,), payload = struct.unpack(">d", payload[:8]), payload[8:]
            names = [n for n in payload.decode(errors="replace").split(",") if n]
            types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            ok = bool(names) and "NOT_FOUND" not in types and 0 < freq <= 1 / self.step_s
            if ok and not c.started:
                c.outputs = _Recipe(1, names, types, max(1, round(1 / (freq * self.step_s))))
            return encode_package(ptype, bytes([1 if ok else 0]) + ",".join(types).encode())
        if ptype == SETUP_INPUTS:
            names = [n for n in payload.decode(errors="replace").split(",") if n]
            types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            taken = {n for other in self._clients.values() if isinstance(other, _Client) and other is not c
                     for r in other.inputs.values() for n in r.names}
            types = ["IN_USE" if n in taken and t != "NOT_FOUND" else t for n, t in zip(names, types)]
            ok = bool(names) and not {"NOT_FOUND", "IN_USE"} & set(types)
            rid = 0
            if ok:
                rid = len(c.inputs) + 1
                c.inputs[rid] = _Recipe(rid, names, types)
            return encode_package(ptype, bytes([rid]) + ",".join(types).encode())
        if ptype == START:
            ok = c.outputs is not None or bool(c.inputs)
            c.started = c.started or ok
            return encode_package(ptype, bytes([ok]))
        if ptype == PAUSE:
            c.started = False
            return encode_package(ptype, b"\x01")
        if ptype == DATA_PACKAGE:
            recipe = c.inputs.get(payload[0]) if payload else None
            if recipe is None or not c.started:
                return text_message(f"data package for unknown input recipe {payload[:1].hex()}", level=2)
            try:
                values = unpack_fields(recipe.types, payload[1:])
            except struct.error:
                return text_message(f"data package of {len(payload) - 1} bytes for recipe {recipe.rid}", level=2)
            for n, v in zip(recipe.names, values):
                if n in self.registers:
                    self.registers[n] = v
            if self.script is not None:
                self.script.on_input()
            return None
        return text_message(f"unknown package type {ptype}", level=2)

    def _step(self) -> None:
        self.steps += 1
        if self.script is not None:
            self.script.step(self.step_s)
        state = None
        for c in list(self._clients.values()):
            if isinstance(c, _Client) and c.started and c.outputs is not None and self.steps % c.outputs.every == 0:
                r = c.outputs
                state = self._state() if state is None else state
                body = pack_fields(r.types, [self.output(n, state) for n in r.names])
                self._send(c.sock, encode_package(DATA_PACKAGE, bytes([r.rid]) + body))

    def move_towards(self, q_target, dt: float) -> None:
        """One controller step of the joints towards ``q_target`` within ``dq_max``."""
        step = np.clip(np.asarray(q_target, dtype=float) - self.q, -self.dq_max * dt, self.dq_max * dt)
        self.q = self.q + step
        self.dq = step / dt

    def move_at(self, dq, dt: float) -> None:
        self.dq = np.clip(np.asarray(dq, dtype=float), -self.dq_max, self.dq_max)
        self.q = self.q + self.dq * dt

    # --- dashboard and script ports ---------------------------------------------------
    def _dashboard(self, cmd: str) -> str:
        self.dashboard.append(cmd)
        major, minor, bugfix, build = self.version
        answers = {
            "is in remote control": "true" if self.remote_control else "false",
            "PolyscopeVersion": f"URSoftware {major}.{minor}.{bugfix}.{build} (simulated)",
            "version": f"{major}.{minor}.{bugfix}.{build}", "get serial number": "20185500001",
            "get robot model": self.robot_model,
            "robotmode": "Robotmode: RUNNING", "safetystatus": "Safetystatus: NORMAL",
            "safetymode": "Safetymode: NORMAL", "programState": "STOPPED ",
            "running": f"Program running: {str(self.runtime_state == RUNTIME_PLAYING).lower()}",
            "stop": "Stopped", "pause": "Pausing program", "play": "Starting program",
            "power on": "Powering on", "brake release": "Brake releasing", "close popup": "closing popup",
            "unlock protective stop": "Protective stop releasing", "quit": "Disconnected",
        }
        if cmd == "stop":
            self.runtime_state, self.script = RUNTIME_STOPPED, None
        return answers.get(cmd, f"could not understand: '{cmd}'")

    def _script(self, text: str) -> None:
        """A URScript received (the caller holds the lock)."""
        self.scripts.append(text)
        if "def rtde_control" in text:
            offset = re.search(r"reg_offset_int = (?:#[^\n]*\n)?\s*(\d+)", text)  # ur_rtde writes a comment first
            self.script = ControlScriptEmulator(self, upper_range=bool(offset) and offset.group(1) == "24")
            self.runtime_state = RUNTIME_PLAYING
        # any other script is taken and not run (the simulated controller runs no URScript)


    def summary(self) -> dict:
        """What the controller saw, as plain data (for a controller in another process)."""
        with self._lock:
            return {"requests": list(self.requests), "dashboard": list(self.dashboard),
                    "scripts": len(self.scripts), "script_commands": list(self.script_commands),
                    "q": self.q.tolist(), "runtime_state": self.runtime_state, "steps": self.steps}


def payload_wrench(ctrl: SimURController, mass_kg: float, com_sensor_m, bias=(0.0,) * 6) -> Callable:
    """A wrist sensor's reading on ``ctrl``'s arm (the UR5 model) carrying a payload of
    ``mass_kg`` at ``com_sensor_m`` (3,) m, plus ``bias`` (6,): ``-Y(q) pi + bias`` with
    Pinocchio's regressor at the controller's joints now (still: gravity only)."""
    from forcelfd.payload import PayloadParams, regressor
    from forcelfd.robot import load_arm

    arm = load_arm()
    data, pi, b = arm.model.createData(), PayloadParams.from_inertia(mass_kg, com_sensor_m).pi, np.asarray(bias, float)
    return lambda: -regressor(arm, ctrl.q, data=data) @ pi + b


def _serve(kwargs: dict, netft: dict | None, ready, stop, results) -> None:
    try:
        ctrl = SimURController(**kwargs).start()
    except OSError as err:
        results.put({"error": f"{err.strerror or err}"})
        ready.set()
        return
    box = None
    if netft is not None:  # a Net F/T on the arm's wrist, reading the payload the arm carries
        from .netft import SimNetFT

        box = SimNetFT(payload_wrench(ctrl, **netft), host=ctrl.host).start()
        results.put({"netft": list(box.address)})
    ready.set()
    try:
        stop.wait()
        results.put(ctrl.summary())
    finally:
        if box is not None:
            box.close()
        ctrl.close()


class ControllerProcess:
    """A :class:`SimURController` in its own process (``SimURController(**kwargs)``).

    ur_rtde's Python bindings keep the GIL while they wait for the controller (its
    constructors block until the handshake ends), so a controller thread in the client's
    process would never answer: tests run it in a spawned process.  ``start()`` waits until
    it listens; ``close()`` stops it and returns :meth:`SimURController.summary`.
    ``netft``: also a simulated Net F/T box on the wrist (:class:`.netft.SimNetFT`, the same
    host, a free UDP port: :attr:`netft_address`) reading :func:`payload_wrench` of
    ``netft = {"mass_kg": ..., "com_sensor_m": ..., "bias": ...}``: a bench for
    ``forcelfd identify --arm ur-rtde``."""

    def __init__(self, netft: dict | None = None, **kwargs):
        import multiprocessing as mp

        self._ctx = mp.get_context("spawn")
        self.kwargs, self.host = kwargs, kwargs.get("host", "127.0.0.1")
        self._ready, self._stop, self._results = self._ctx.Event(), self._ctx.Event(), self._ctx.Queue()
        self._proc = None
        self.netft, self.netft_address = netft, None
        self.summary: dict | None = None

    def start(self, timeout_s: float = 30.0) -> "ControllerProcess":
        self._proc = self._ctx.Process(target=_serve, args=(self.kwargs, self.netft, self._ready, self._stop, self._results),
                                       name="sim-ur-controller", daemon=True)
        self._proc.start()
        if not self._ready.wait(timeout_s):
            self.close()
            raise TimeoutError(f"the simulated UR controller did not start within {timeout_s:g} s")
        if self.netft is not None or not self._results.empty():
            first = self._results.get(timeout=timeout_s)
            if "error" in first:
                self.close()
                raise OSError(f"the simulated UR controller cannot listen on {self.host}: {first['error']}")
            self.netft_address = tuple(first["netft"])
        return self

    def close(self) -> dict | None:
        if self._proc is not None:
            self._stop.set()
            try:
                self.summary = self._results.get(timeout=10 if self._proc.is_alive() else 0.5)
            except Exception:  # noqa: BLE001 - a controller that died has nothing to report
                self.summary = None
            self._proc.join(10)
            if self._proc.is_alive():
                self._proc.kill()
            self._proc = None
        return self.summary

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
        return False


# the command codes of ur_rtde's control script (its ``process_cmd``)
CMD_SPEEDJ, CMD_SERVOJ, CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_STOPJ, CMD_STOP_SCRIPT = 9, 11, 15, 16, 34, 255
# the script's "realtime" commands: processed and answered "ready" (1), never "done" (2)
_REALTIME = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}


class ControlScriptEmulator:
    """What ur_rtde's control script does with its registers, for the commands forcelfd sends.

    The script signals ready (output integer register 0 = 1), reads a command from input
    integer register 0 and its arguments from the input double registers (+ the offset: 24
    in the upper range), sets register 0 to 2 ("done") for a one-shot command, and back to 1
    when the client writes command 0.  servoJ: the joints follow the target in registers 0-5;
    speedJ: they move at the velocity in 0-5; servoStop / speedStop / stopJ stop them;
    255 ends the script."""

    def __init__(self, ctrl: SimURController, upper_range: bool = False):
        self.ctrl, self.off = ctrl, 24 if upper_range else 0
        self.mode, self.target = None, ctrl.q.copy()
        self.commands = ctrl.script_commands  # every command the script processed
        self.executing = False
        self._reg_out(0, 1)

    def _reg_out(self, i: int, v: int) -> None:
        self.ctrl.registers[f"output_int_register_{i + self.off}"] = v

    def _reg_in(self, i: int) -> int:
        return self.ctrl.registers[f"input_int_register_{i + self.off}"]

    def _doubles(self, start: int, n: int = 6) -> np.ndarray:
        return np.array([self.ctrl.registers[f"input_double_register_{i + self.off}"] for i in range(start, start + n)])

    def on_input(self) -> None:
        cmd = self._reg_in(0)
        if cmd == 0:
            self.executing = False
            self._reg_out(0, 1)
            return
        if cmd not in _REALTIME:
            if self.executing:  # a one-shot command is processed once, until the client writes 0
                return
            self.executing = True
        self.commands.append(cmd)
        if cmd == CMD_SERVOJ:
            self.mode, self.target = "servo", self._doubles(0)
        elif cmd == CMD_SPEEDJ:
            self.mode, self.target = "speed", self._doubles(0)
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ):
            self.mode = None
        elif cmd == CMD_STOP_SCRIPT:
            self.mode = None
            self.ctrl.runtime_state, self.ctrl.script = RUNTIME_STOPPED, None
        self._reg_out(0, 1 if cmd in _REALTIME else 2)

    def step(self, dt: float) -> None:
        if self.mode == "servo":
            self.ctrl.move_towards(self.target, dt)
        elif self.mode == "speed":
            self.ctrl.move_at(self.target, dt)
        else:
            self.ctrl.dq = np.zeros(6)


__all__ = ["ControlScriptEmulator", "ControllerProcess", "payload_wrench", "DATA_PACKAGE", "INPUT_TYPES", "OUTPUT_TYPES", "RTDE_PORT", "SimURController",
           "decode_header", "encode_package", "pack_fields", "unpack_fields"]
