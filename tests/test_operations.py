"""docs/operations.md and config/marker-tracker.service say what the code does: the unit
runs the real command line, and every field of a real daemon's status is explained."""

from __future__ import annotations

import configparser
import json
import shlex
import threading

from helpers import REPO, free_port

from tracker.app.cli import build_parser

UNIT = REPO / "config" / "marker-tracker.service"
DOC = (REPO / "docs" / "operations.md").read_text()


def unit() -> configparser.ConfigParser:
    p = configparser.ConfigParser(strict=False, interpolation=None, comment_prefixes=("#",))
    p.optionxform = str  # systemd's keys are case-sensitive
    p.read_string(UNIT.read_text())
    return p


def test_the_unit_runs_tracker_run_from_the_venv_and_restarts_on_failure():
    u = unit()
    assert set(u.sections()) == {"Unit", "Service", "Install"}
    s = u["Service"]
    argv = shlex.split(s["ExecStart"])
    assert argv[0].endswith("/.venv/bin/tracker") and argv[0].startswith("/"), argv
    args = build_parser().parse_args(argv[1:])  # the command line the daemon really takes
    assert args.func.__name__ == "_run" and args.config.startswith("/etc/"), args
    assert s["Restart"] == "on-failure" and s["KillSignal"] == "SIGTERM"
    assert s["StandardError"] == "journal" and int(s["RestartSec"]) > 0
    assert int(u["Unit"]["StartLimitBurst"]) > 1  # a config that never starts stops retrying
    assert u["Install"]["WantedBy"] == "multi-user.target"
    assert "config/marker-tracker.service" in DOC


def test_every_status_field_of_a_running_daemon_is_in_the_health_table(
    tmp_path, small_recording, json_log
):
    from tracker.app import config
    from tracker.app.service import Daemon
    from tracker.schema import status_header

    cfg = tmp_path / "d.toml"
    cfg.write_text(
        f'[camera]\nname = "d"\ndriver = "replay"\n[camera.replay]\npath = "{small_recording}"\n'
        'speed = 0\nloop = false\n[marker]\n[prior]\nsource = "zenoh"\nkey = "cell/pose"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
    )
    d = Daemon(config.load(cfg))
    th = threading.Thread(target=d.run)
    th.start()
    th.join(timeout=30)
    assert not th.is_alive()
    final = [json.loads(line) for line in json_log.getvalue().splitlines()]
    final = next(e for e in final if e["msg"] == "final status")
    fields = set(final) - {"t", "level", "logger", "msg"}
    fields |= set(status_header("d", "0" * 16, 0, 0))
    fields |= {f"robot.{k}" for k in final["robot"]}
    table = DOC.split("## Health", 1)[1].split("## Faults", 1)[0]
    missing = sorted(
        f for f in fields if f"`{f}`" not in table and f"`{f.split('.')[-1]}`" not in table
    )
    assert not missing, missing
