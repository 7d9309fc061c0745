"""The simulated controller's logic, without sockets: the RTDE registers, the control
script ur-rtde uploads (acted, not interpreted: the command protocol on the registers),
the watchdog, and the values of the output fields.

The script is driven once per controller cycle (``cycle``), as the real one runs one
``sync()`` per cycle: read ``input_int_register_0``; a real-time command (servoL 24,
speedL 10, …) is applied and the script signals ready (``output_int_register_0 = 1``);
0 means idle (ready); any other command runs once and signals done (2) until the client
clears it; 255 ends the program.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from drivers.ur_sim.rtde_wire import Recipe, field_count
from tracker.sim.ur_model import URModel

log = logging.getLogger("drivers.ur_sim")

N_REGISTERS = 48
READY, DONE = 1, 2
CMD_SPEEDL, CMD_SPEED_STOP, CMD_SERVO_STOP = 10, 15, 16
CMD_SERVOL, CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 24, 35, 255
# Real-time commands as the script's main loop lists them: applied every cycle they are
# present, then "ready" at once (the client does not wait for "done").
REALTIME = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})


def _event(msg: str, **fields: object) -> None:
    log.info(msg, extra={"fields": {"event": msg, **fields}})


class Controller:
    """Registers + control script + watchdog around a :class:`URModel`.

    version: the controller version (major, minor, bugfix, build) it reports.
    Times ``t_s`` are the controller's clock (s), the model's ``t_s``.
    """

    def __init__(self, model: URModel, version: tuple[int, int, int, int]) -> None:
        self.model = model
        self.version = version
        self.in_int = [0] * N_REGISTERS
        self.in_double = [0.0] * N_REGISTERS
        self.out_int = [0] * N_REGISTERS
        self.out_double = [0.0] * N_REGISTERS
        self._executing = False
        self._watchdog_hz: float | None = None
        self._last_cmd_write_s = 0.0
        self.programs_started = 0

    # ----------------------------------------------------------------- inputs

    def write_inputs(self, values: dict[str, object]) -> None:
        """Values from a client ``U`` (already decoded). Non-finite doubles are kept (the
        script checks them when it uses them, as the controller would fault then)."""
        for name, v in values.items():
            if name.startswith("input_int_register_"):
                self.in_int[int(name.rsplit("_", 1)[1])] = int(v)  # type: ignore[call-overload]
            elif name.startswith("input_double_register_"):
                self.in_double[int(name.rsplit("_", 1)[1])] = float(v)  # type: ignore[arg-type]
        if "input_int_register_0" in values:
            # The watchdog watches writes to this register, not changes of its value.
            self._last_cmd_write_s = self.model.t_s

    # ---------------------------------------------------------------- program

    @property
    def program_running(self) -> bool:
        """The control script runs (runtime_state PLAYING)."""
        return self.model.program_running

    def start_program(self, source: str = "script") -> bool:
        """Start the control script (an upload on 30003). False if the arm cannot move."""
        if self.program_running:
            self.stop_program("replaced")
        if not self.model.start_program():
            _event("program refused", reason="arm cannot move", source=source)
            return False
        self._executing = False
        self._watchdog_hz = None
        self._last_cmd_write_s = self.model.t_s
        self.out_int[0] = READY
        self.programs_started += 1
        _event("program started", source=source, t_s=round(self.model.t_s, 4))
        return True

    def stop_program(self, reason: str) -> None:
        """End the program (motion stops at the model's deceleration limit)."""
        was = self.program_running
        self.model.stop_program()
        self._watchdog_hz = None
        self._executing = False
        if was:
            _event("program stopped", reason=reason, t_s=round(self.model.t_s, 4))

    def fault(self, reason: str) -> None:
        """A fault the real controller would raise (bad number): program stops."""
        log.warning(reason, extra={"fields": {"event": "fault"}})
        self.stop_program(f"fault: {reason}")

    # ------------------------------------------------------------------ cycle

    def cycle(self) -> None:
        """One controller cycle of the control script (call before ``model.step``)."""
        m = self.model
        if not m.program_running:
            return
        if (
            self._watchdog_hz is not None
            and m.t_s - self._last_cmd_write_s > 1.0 / self._watchdog_hz
        ):
            self.stop_program("watchdog")
            return
        cmd = self.in_int[0]
        if cmd in REALTIME:
            if self._process(cmd):
                self.out_int[0] = READY
        elif cmd == 0:
            self._executing = False
            self.out_int[0] = READY
        elif not self._executing:
            self._executing = True
            if self._process(cmd) and cmd != CMD_STOP_SCRIPT:
                self.out_int[0] = DONE

    def _doubles(self, n: int) -> list[float] | None:
        d = self.in_double[:n]
        return d if all(math.isfinite(x) for x in d) else None

    def _process(self, cmd: int) -> bool:
        """Act one command; False when the program ended (stop script or a fault)."""
        m = self.model
        if cmd == CMD_SERVOL:
            d = self._doubles(11)
            if d is None:
                self.fault(f"servoL with a non-finite number: {self.in_double[:11]}")
                return False
            try:
                m.servo_l(d[0:6], lookahead_s=d[9], gain=d[10])
            except ValueError as e:
                self.fault(f"servoL refused: {e}")
                return False
        elif cmd == CMD_SPEEDL:
            d = self._doubles(8)
            if d is None:
                self.fault(f"speedL with a non-finite number: {self.in_double[:8]}")
                return False
            try:
                m.speed_l(d[0:6], acc=d[6])
            except ValueError as e:
                self.fault(f"speedL refused: {e}")
                return False
        elif cmd in (CMD_SPEED_STOP, CMD_SERVO_STOP):
            dec = self.in_double[0]
            if not (math.isfinite(dec) and dec > 0):
                self.fault(f"stop with deceleration {dec}")
                return False
            m.stop(dec)
        elif cmd == CMD_SET_WATCHDOG:
            hz = self.in_double[0]
            if not (math.isfinite(hz) and hz > 0):
                self.fault(f"setWatchdog with frequency {hz}")
                return False
            self._watchdog_hz = hz
            self._last_cmd_write_s = m.t_s
        elif cmd == CMD_STOP_SCRIPT:
            self.stop_program("stopScript")
            return False
        # Any other command: acknowledged as done, without effect (not simulated).
        return True

    # ---------------------------------------------------------------- outputs

    def snapshot(self) -> dict[str, object]:
        """The output fields that are not zero, by RTDE name (vectors as sequences)."""
        m = self.model
        reported = m.reported_pose()
        s: dict[str, object] = {
            "timestamp": m.t_s,
            "actual_TCP_pose": reported,
            "target_TCP_pose": m.target_pose(),
            "actual_TCP_speed": m.twist,
            "target_TCP_speed": m.twist,
            "robot_mode": m.robot_mode,
            "safety_mode": m.safety_mode,
            "safety_status": m.safety_mode,
            "runtime_state": m.runtime_state,
            "robot_status_bits": m.robot_status_bits,
            "safety_status_bits": m.safety_status_bits,
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0 if m.robot_mode >= 5 else 0.0,
            "joint_mode": (253,) * 6 if m.robot_mode == 7 else (236,) * 6,
            "actual_tool_accelerometer": (0.0, 0.0, 9.81),
        }
        for i in range(N_REGISTERS):
            s[f"output_int_register_{i}"] = self.out_int[i]
            s[f"output_double_register_{i}"] = self.out_double[i]
        return s


def flatten(recipe: Recipe, snapshot: dict[str, object]) -> list[object]:
    """The scalars of one output ``U`` for ``recipe``, in its order; fields the snapshot
    does not have are zero."""
    out: list[object] = []
    for name, t in zip(recipe.names, recipe.types, strict=True):
        n = field_count(t)
        v = snapshot.get(name)
        if n == 1:
            out.append(0 if v is None else v)
        elif v is None:
            out.extend((0,) * n)
        else:
            out.extend(np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)  # type: ignore[arg-type]
    return out


def encode_pose(values: Sequence[float]) -> str:
    """A pose vector as the dashboard's ``sim`` commands print it: a JSON list."""
    return "[" + ", ".join(repr(float(x)) for x in values) + "]"
