"""``[serial]`` and ``[trigger]``: bad values are one line naming the key (exit 2 from
the command), good ones reach the daemon's config."""

from __future__ import annotations

import pytest
from helpers import run_cli

from tracker.app.config import SerialConfig, TriggerConfig, load
from tracker.errors import InputError

BASE = """[camera]
name = "s"
driver = "replay"
[camera.replay]
path = "{rec}"
[marker]
"""


def _write(tmp_path, extra: str):
    rec = tmp_path / "rec"
    rec.mkdir(exist_ok=True)
    (rec / "recording.json").write_text("{}")
    p = tmp_path / "s.toml"
    p.write_text(BASE.format(rec=rec) + extra)
    return p


SERIAL = '[serial]\nport = "/dev/ttyUSB0"\n'
TRIGGER = '[trigger]\nport = "/dev/ttyUSB1"\n'

BAD = {
    "no port": ("[serial]\nbaud = 9600\n", "serial.port", "missing"),
    "relative port": ('[serial]\nport = "ttyUSB0"\n', "serial.port", "a device path"),
    "empty port": ('[serial]\nport = ""\n', "serial.port", "a device path"),
    "port as a number": ("[serial]\nport = 0\n", "serial.port", "expected a string"),
    "baud as a word": (SERIAL + 'baud = "fast"\n', "serial.baud", "an integer"),
    "baud too low": (SERIAL + "baud = 50\n", "serial.baud", "300–4000000"),
    "baud as a float": (SERIAL + "baud = 115200.0\n", "serial.baud", "an integer"),
    "rate zero": (SERIAL + "rate_hz = 0\n", "serial.rate_hz", "0.1–2000"),
    "rate NaN": (SERIAL + "rate_hz = nan\n", "serial.rate_hz", "finite"),
    "rate beyond the line": (
        SERIAL + "baud = 9600\nrate_hz = 50\n",
        "serial.rate_hz",
        "need 48000 baud",
    ),
    "enabled as a word": (SERIAL + 'enabled = "yes"\n', "serial.enabled", "true or false"),
    "unknown serial key": (SERIAL + "parity = 1\n", "serial.parity", "unknown key"),
    "trigger mode": (TRIGGER + 'mode = "rts"\n', "trigger.mode", "one of bytes, cts, dsr"),
    "trigger window zero": (TRIGGER + "window_s = 0\n", "trigger.window_s", "0.0001–1"),
    "trigger window huge": (TRIGGER + "window_s = 10\n", "trigger.window_s", "0.0001–1"),
    "trigger poll slow": (TRIGGER + "poll_hz = 1\n", "trigger.poll_hz", "100–10000"),
    "trigger without port": ('[trigger]\nmode = "cts"\n', "trigger.port", "missing"),
    "one port for both": (
        SERIAL + '[trigger]\nport = "/dev/ttyUSB0"\n',
        "trigger.port",
        "a port of its own",
    ),
}


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_serial_or_trigger_value_is_one_line_naming_the_key(tmp_path, name):
    extra, key, say = BAD[name]
    cfg = _write(tmp_path, extra)
    with pytest.raises(InputError) as e:
        load(cfg)
    msg = str(e.value)
    assert msg.startswith(f"{cfg}: {key}: ") and say in msg and "\n" not in msg


def test_a_trigger_window_as_long_as_a_frame_is_refused(tmp_path):
    p = tmp_path / "oak.toml"
    p.write_text('[camera]\nname = "s"\ndriver = "depthai"\n[camera.depthai]\nfps = 120\n'
                 f"[marker]\n[extrinsics]\nsource = \"none\"\n[prior]\nsource = \"none\"\n"
                 f"{TRIGGER}window_s = 0.01\n")  # fmt: skip
    with pytest.raises(InputError) as e:
        load(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: trigger.window_s: ") and "camera.depthai.fps = 120" in msg
    p.write_text(p.read_text().replace("window_s = 0.01", "window_s = 0.005"))
    assert load(p).trigger.window_s == 0.005


def test_the_command_refuses_it_with_exit_2_and_one_line(tmp_path):
    cfg = _write(tmp_path, SERIAL + "baud = 9600\nrate_hz = 50\n")
    p = run_cli("run", "--config", cfg, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "serial.rate_hz" in lines[0], p.stderr


def test_good_sections_load_and_enabled_false_turns_them_off(tmp_path):
    c = load(_write(tmp_path, SERIAL + 'rate_hz = 25\n[trigger]\nport = "/dev/ttyS1"\n'
                    'mode = "dsr"\nwindow_s = 0.005\n'))  # fmt: skip
    assert c.serial == SerialConfig(port="/dev/ttyUSB0", rate_hz=25.0)
    assert c.trigger == TriggerConfig(port="/dev/ttyS1", mode="dsr", window_s=0.005)
    c = load(_write(tmp_path, SERIAL + "enabled = false\n" + TRIGGER + "enabled = false\n"))
    assert c.serial is None and c.trigger is None
    assert load(_write(tmp_path, "")).serial is None
