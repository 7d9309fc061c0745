import pytest

from drivers.ur_sim import rtde_wire as w
from drivers.ur_sim.server import parse_version
from tracker.app import cli


@pytest.mark.parametrize(
    "argv",
    [
        ["--version", "7.0.0"],
        ["--version", "5.x"],
        ["--rate", "nan"],
        ["--rate", "0"],
        ["--host", "not-an-ip"],
        ["--error-mm", "nan"],
        ["--error-deg", "-1"],
        ["--error-mm", "500"],
    ],
)
def test_bad_options_are_one_line_and_exit_2(argv, capsys):
    assert cli.main(["sim-robot", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tracker: ")


def test_versions():
    assert parse_version("5.11.1") == (5, 11, 1, 0)
    assert parse_version("3.15.7.106331") == (3, 15, 7, 106331)


def test_wire_round_trip_and_types():
    buf = bytearray(w.package(w.START) + w.package(w.SETUP_INPUTS, b"input_int_register_0"))
    buf += w.package(w.DATA_PACKAGE)[:2]  # an incomplete one stays in the buffer
    assert list(w.split_packages(buf)) == [
        (w.START, b""),
        (w.SETUP_INPUTS, b"input_int_register_0"),
    ]
    assert len(buf) == 2
    assert w.output_type("actual_TCP_pose") == "VECTOR6D"
    assert w.output_type("payload_cog") == "VECTOR3D"
    assert w.output_type("output_double_register_19") == "DOUBLE"
    assert w.output_type("no_such_field") == "NOT_FOUND"
    r = w.Recipe(2, ("input_int_register_0", "input_double_register_0"), ("INT32", "DOUBLE"))
    assert w.decode_inputs(r, r.fmt.pack(24, 0.5)) == {
        "input_int_register_0": 24,
        "input_double_register_0": 0.5,
    }
    with pytest.raises(ValueError):
        w.decode_inputs(r, b"\x00")


def test_the_kinematic_error_option_spreads_over_the_axes():
    import math

    import numpy as np

    from tracker.app.sim_robot import kinematic_error

    e = kinematic_error("5", "1")
    assert np.linalg.norm(e[:3]) == pytest.approx(0.005)
    assert np.linalg.norm(e[3:]) == pytest.approx(math.radians(1.0))
