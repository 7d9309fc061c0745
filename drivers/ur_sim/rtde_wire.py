"""RTDE framing and field encoding, as a UR controller speaks it (pure: bytes in, bytes out).

A package is ``uint16 size`` (big-endian, header included), ``uint8 type``, payload. The
output type table below is the controller's answer to an ``O`` setup, by field name; it
covers every name ur-rtde 1.6.5's receive and control interfaces ask for on 3.x and 5.x.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

V_REQUEST_PROTOCOL_VERSION = 86  # 'V'
V_GET_URCONTROL_VERSION = 118  # 'v'
TEXT_MESSAGE = 77  # 'M'
DATA_PACKAGE = 85  # 'U'
SETUP_OUTPUTS = 79  # 'O'
SETUP_INPUTS = 73  # 'I'
START = 83  # 'S'
PAUSE = 80  # 'P'

HEADER = struct.Struct(">HB")

#: struct format of each RTDE type (big-endian, no padding).
TYPE_FORMAT = {
    "BOOL": "?",
    "UINT8": "B",
    "INT32": "i",
    "UINT32": "I",
    "UINT64": "Q",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_V6 = "VECTOR6D"
_OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    **{n: _V6 for n in (
        "target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
        "actual_qd", "actual_qdd", "actual_current", "actual_current_as_torque",
        "actual_moment", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed",
        "actual_TCP_force", "target_TCP_pose", "target_TCP_speed", "joint_temperatures",
        "actual_joint_voltage", "ft_raw_wrench", "payload_inertia", "tcp_offset",
    )},
    **{n: "VECTOR3D" for n in (
        "actual_tool_accelerometer", "payload_cog", "elbow_position", "elbow_velocity",
    )},
    **{n: "DOUBLE" for n in (
        "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
        "actual_main_voltage", "actual_robot_voltage", "actual_robot_current",
        "standard_analog_input0", "standard_analog_input1", "standard_analog_output0",
        "standard_analog_output1", "payload", "tool_analog_input0", "tool_analog_input1",
        "tool_output_voltage", "tool_output_current", "tool_temperature", "tcp_force_scalar",
        "io_current",
    )},
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "actual_digital_input_bits": "UINT64",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "tool_mode": "UINT32",
    "analog_io_types": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_output_mode": "UINT8",
    "safety_status": "INT32",
}  # fmt: skip

_OUT_REG = re.compile(r"output_(int|double)_register_(\d+)$")
_IN_REG = re.compile(r"input_(int|double|bit)_register_(\d+)$")
_REG_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}
_INPUT_TYPES = {
    "external_force_torque": "VECTOR6D",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
}


def output_type(name: str) -> str:
    """The RTDE type of output field ``name``, or ``NOT_FOUND``."""
    if name in _OUTPUT_TYPES:
        return _OUTPUT_TYPES[name]
    m = _OUT_REG.match(name)
    if m and int(m.group(2)) < 48:
        return _REG_TYPES[m.group(1)]
    return "NOT_FOUND"


def input_type(name: str) -> str:
    """The RTDE type of input field ``name``, or ``NOT_FOUND``."""
    if name in _INPUT_TYPES:
        return _INPUT_TYPES[name]
    m = _IN_REG.match(name)
    if m and int(m.group(2)) < (64 if m.group(1) == "bit" else 48):
        return _REG_TYPES[m.group(1)]
    return "NOT_FOUND"


def package(kind: int, payload: bytes = b"") -> bytes:
    """One RTDE package: header (size incl. header, type) + payload."""
    size = HEADER.size + len(payload)
    if size > 0xFFFF:
        raise ValueError(f"RTDE package too large: {size} bytes")
    return HEADER.pack(size, kind) + payload


def split_packages(buf: bytearray) -> Iterator[tuple[int, bytes]]:
    """Take every complete package off the front of ``buf`` (in place): (type, payload).
    Raises ValueError on a size below the header's (a broken stream)."""
    while len(buf) >= HEADER.size:
        size, kind = HEADER.unpack_from(buf)
        if size < HEADER.size:
            raise ValueError(f"RTDE package size {size} < header")
        if len(buf) < size:
            return
        payload = bytes(buf[HEADER.size : size])
        del buf[:size]
        yield kind, payload


def _names(payload: bytes) -> list[str]:
    return [n for n in payload.decode("ascii", "replace").split(",") if n]


def parse_output_setup(payload: bytes) -> tuple[float, list[str]]:
    """An ``O`` request: (frequency Hz, field names)."""
    if len(payload) < 8:
        raise ValueError("O setup shorter than its frequency")
    (freq,) = struct.unpack_from(">d", payload)
    return freq, _names(payload[8:])


def parse_input_setup(payload: bytes) -> list[str]:
    """An ``I`` request: the field names."""
    return _names(payload)


@dataclass(frozen=True)
class Recipe:
    """A setup recipe: its id, field names and types, and the struct that packs them."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Every field is known."""
        return "NOT_FOUND" not in self.types

    @cached_property
    def fmt(self) -> struct.Struct:
        """The struct of the fields after the recipe id (big-endian)."""
        return struct.Struct(">" + "".join(TYPE_FORMAT[t] for t in self.types))

    def setup_answer(self) -> bytes:
        """The controller's answer payload: recipe id + ``TYPE,TYPE,…``."""
        return bytes([self.recipe_id]) + ",".join(self.types).encode("ascii")


def field_count(rtde_type: str) -> int:
    """How many scalars a field of this type packs (1, 3 or 6)."""
    f = TYPE_FORMAT[rtde_type]
    return int(f[:-1]) if len(f) > 1 else 1


def decode_inputs(recipe: Recipe, payload_after_id: bytes) -> dict[str, object]:
    """A client ``U`` (without its recipe id byte) as {name: value}; vectors as tuples.
    Raises ValueError when the size does not match the recipe."""
    try:
        values = recipe.fmt.unpack(payload_after_id)
    except struct.error as e:
        raise ValueError(f"input recipe {recipe.recipe_id}: {e}") from None
    out: dict[str, object] = {}
    i = 0
    for name, t in zip(recipe.names, recipe.types, strict=True):
        n = field_count(t)
        out[name] = values[i] if n == 1 else tuple(values[i : i + n])
        i += n
    return out
