"""`tracker servo` end to end: the real command in a subprocess against the UR controller
simulator (`tracker sim-robot`, its own process on a free 127.0.0.x), with the sim-cell
config (a camera rendering the mark at the simulator's true TCP). Observed from here
through a real Zenoh session on 127.0.0.1 (``tracker/cell/servo``, the control key) and
the simulator's dashboard (``sim true_pose``, ``sim state``, ``sim protective_stop``,
``sim teleport``). Hard thread timeouts: a hang in ur-rtde is not interruptible."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import ESERIES, REPO, URSim, free_port, free_sim_host, run_cli, wait_until

from drivers.zenoh_io import session_config
from drivers.zenoh_servo import publish_target
from tracker.servo.messages import validate_servo
from tracker.transforms import T_from_rotvec

CELL = "cell"
SERVO_KEY, TARGET_KEY = f"tracker/{CELL}/servo", f"tracker/{CELL}/target"
#: The simulator's home TCP (the tool: T_tcp_tool is the identity in sim-cell).
HOME = [0.3, -0.2, 0.4, 0.0, 3.14, 0.0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """One simulator for the module; each test teleports the arm home first."""
    host = free_sim_host()
    s = URSim(host, ESERIES, tmp_path_factory.mktemp("ursim") / f"sim-{host}.log")
    yield s
    s.stop()


def _state(sim: URSim) -> dict:
    return json.loads(sim.cmd("sim state"))


def _at_rest(sim: URSim) -> bool:
    return not any(_state(sim)["twist"])


def _home(sim: URSim) -> None:
    # A previous test's stop may leave the protective stop or the arm coasting.
    sim.cmd("sim estop_release")
    assert wait_until(lambda: _at_rest(sim), 3.0, 0.05)
    assert sim.cmd("sim teleport " + " ".join(map(str, HOME))) == "ok"


def _config(tmp_path: Path, host: str, port: int, servo: str = "",
            limits: str = "horizon_s = 0.5", extra: str = "") -> Path:  # fmt: skip
    """config/sim-cell.toml pointed at ``host`` and Zenoh on 127.0.0.1:``port``, with
    lines added to [servo] and [servo.limits] and tables after them.

    The RTDE watchdog at 2 Hz, not the cell's 4: this 2-core machine, shared with other
    test runs (and here with the simulator, the servo's 500 Hz child and its renderer),
    can hold the streaming process off its core for 100–200 ms, and the arm would stop,
    rightly (the watchdog is tests/drivers/test_ur_control.py's subject, not this
    file's). The box check's horizon follows it."""
    text = (REPO / "config" / "sim-cell.toml").read_text()
    assert "watchdog_hz = 4\n" in text and "horizon_s = 0.25\n" in text
    text = text.replace("watchdog_hz = 4\n", "watchdog_hz = 2\n")
    text = text.replace("horizon_s = 0.25\n", "")  # the test's own below
    text = text.replace('"camera-demo.yaml"', f'"{REPO / "config" / "camera-demo.yaml"}"')
    text = re.sub(r'(robot_host|host) = "127\.0\.0\.1"', rf'\1 = "{host}"', text)
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    text = text.replace("[servo]\n", f"[servo]\n{servo}\n", 1)
    text = text.replace("[servo.limits]\n", f"[servo.limits]\n{limits}\n", 1)
    assert text.count(f'"{host}"') == 2 and str(port) in text
    p = tmp_path / f"cell-{port}.toml"
    p.write_text(text + "\n" + extra)
    return p


class Servo:
    """`tracker servo` in a subprocess, its JSON log in a file, and a Zenoh session of
    this test on its endpoint collecting every ``tracker/cell/servo`` message."""

    def __init__(self, tmp_path: Path, config: Path, port: int, *args: object) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.log_path = tmp_path / f"servo-{port}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tracker.app.cli", "servo", "--config", str(config),
             *map(str, args)],
            stdout=subprocess.DEVNULL, stderr=self._log, cwd=REPO,
        )  # fmt: skip
        self.messages: list[dict] = []
        self._lock = threading.Lock()
        self.session = None
        # Connect once it listens (a session opened earlier reaches it only on a retry).
        ok = wait_until(lambda: "servo started" in self.log() or self.proc.poll() is not None,
                        30.0, 0.05)  # fmt: skip
        if not ok or self.proc.poll() is not None:
            self.stop()
            raise AssertionError(f"the servo did not start: {self.log()[-3000:]}")
        self.session = zenoh.open(session_config("peer", (), (self.endpoint,)))
        self._sub = self.session.declare_subscriber(SERVO_KEY, self._on_sample)
        assert self.wait(lambda m: True, 10.0), self.log()[-3000:]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.messages.append(msg)

    def since(self, i: int = 0) -> list[dict]:
        with self._lock:
            return self.messages[i:]

    def count(self) -> int:
        with self._lock:
            return len(self.messages)

    def wait(self, pred, timeout: float, after: int = 0) -> dict | None:
        """The first message from index ``after`` on for which ``pred`` holds."""
        found: list[dict] = []

        def look() -> bool:
            found[:] = [m for m in self.since(after) if pred(m)][:1]
            return bool(found)

        wait_until(look, timeout, 0.02)
        return found[0] if found else None

    def log(self) -> str:
        return self.log_path.read_text()

    def log_lines(self) -> list[dict]:
        return [json.loads(x) for x in self.log().splitlines() if x.startswith("{")]

    def events(self, last: int = 30) -> str:
        """The log's last ``last`` events, without the periodic status (a failure's
        story: what was asked, what the driver and the gate did, and when)."""
        lines = [x for x in self.log().splitlines() if x.startswith("{") and '"status"' not in x]
        return "\n".join(lines[-last:])

    def ask(self, word: str) -> subprocess.CompletedProcess[str]:
        return run_cli("servo", word, "--camera", CELL, "--connect", self.endpoint,
                       "--timeout", "5", timeout=30)  # fmt: skip

    def stop(self) -> int | None:
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = None
            self.proc.wait(5)
        self._log.close()
        return rc


def _clients(sim: URSim) -> int:
    """RTDE and script connections the simulator took so far (not the dashboard's)."""
    return sum(e.get("event") == "client connected" and e.get("port") != "dashboard"
               for e in sim.events())  # fmt: skip


def _distance(sim: URSim, target: list[float]) -> float:
    return float(np.linalg.norm(sim.true_pose()[:3] - np.asarray(target[:3])))


def _moves_toward(sim: URSim, target: list[float], timeout: float = 8.0) -> tuple[float, float]:
    """The true TCP's distance from ``target`` before, and once it shrank by > 80 %."""
    d0 = _distance(sim, target)
    wait_until(lambda: _distance(sim, target) < 0.2 * d0, timeout, 0.05)
    return d0, _distance(sim, target)


def _still(sim: URSim, seconds: float) -> float:
    """How far the true TCP moved over ``seconds`` (sampled), m."""
    p0, moved = sim.true_pose()[:3], 0.0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        moved = max(moved, float(np.linalg.norm(sim.true_pose()[:3] - p0)))
        time.sleep(0.05)
    return moved


def _start(request, tmp_path: Path, sim: URSim, *args: object, **config: str) -> Servo:
    port = free_port()
    s = Servo(tmp_path, _config(tmp_path, sim.host, port, **config), port, *args)
    request.addfinalizer(s.stop)
    return s


@pytest.mark.timeout(90, method="thread")
def test_the_servo_moves_the_arm_stops_on_request_and_on_a_protective_stop(sim, tmp_path, request):
    _home(sim)
    target = [HOME[0] + 0.02, *HOME[1:]]
    trajectory = tmp_path / "trajectory.jsonl"
    s = _start(request, tmp_path, sim, "--target", *target, "--seconds", 60,
               "--trajectory", trajectory)  # fmt: skip

    # 1. The arm goes 2 cm toward the target; every status is a valid tracker.servo/1.
    d0, d1 = _moves_toward(sim, target)
    assert d0 == pytest.approx(0.02, abs=1e-3)
    assert d1 < 0.2 * d0, f"{d0=} {d1=}: {s.events()}"
    msgs = s.since()
    assert msgs and all(validate_servo(m) == [] for m in msgs), [
        (m, validate_servo(m)) for m in msgs if validate_servo(m)
    ][:1]
    assert {m["camera"] for m in msgs} == {CELL} and len({m["run_id"] for m in msgs}) == 1
    armed = [m for m in msgs if m["state"] == "armed" and m["error"] is not None]
    assert len(armed) >= 3
    assert armed[-1]["error"]["translation_mm"] < 0.5 * armed[0]["error"]["translation_mm"]
    assert armed[0]["target"]["base"]["position"] == pytest.approx(target[:3], abs=1e-9)
    assert any(m["command"]["kind"] == "speed" and any(m["command"]["twist"]) for m in armed)

    # 2. `tracker servo stop` from another process: stopped, the arm at rest — and it
    # stays so, 2 cm from its target again (put back home at rest), until armed.
    n = s.count()
    r = s.ask("stop")
    assert r.returncode == 0 and "stopped" in r.stdout, r
    stopped = s.wait(lambda m: m["state"] == "stopped", 3.0, n)
    assert stopped is not None and stopped["fault"], s.since(n)[-1:]
    assert wait_until(lambda: _at_rest(sim), 3.0, 0.05), _state(sim)
    assert sim.cmd("sim teleport " + " ".join(map(str, HOME))) == "ok"
    assert _still(sim, 0.6) < 1e-6
    assert s.since()[-1]["state"] == "stopped"
    n = s.count()
    r = s.ask("arm")
    assert r.returncode == 0 and "arm" in r.stdout, r
    assert s.wait(lambda m: m["state"] == "armed", 5.0, n) is not None, s.since(n)[-1:]

    # 3. A protective stop while it moves: stopped, naming it, the arm at rest, a
    # warning in the log; released, it stays stopped until armed.
    assert wait_until(lambda: np.linalg.norm(_state(sim)["twist"][:3]) > 1e-3, 3.0, 0.02)
    n = s.count()
    assert sim.cmd("sim protective_stop") == "ok"
    assert wait_until(lambda: _at_rest(sim), 2.0, 0.05)
    m = s.wait(lambda m: m["state"] == "stopped", 3.0, n)
    assert m is not None and "protective stop" in m["fault"], s.since(n)[-1:]
    assert wait_until(lambda: any(
        e["level"] == "warning" and "protective stop" in e["msg"] for e in s.log_lines()
    ), 2.0), s.events()  # fmt: skip
    assert _distance(sim, target) > 2e-3  # it was stopped before getting there
    assert sim.cmd("sim estop_release") == "ok"
    assert _state(sim)["safety_mode"] == 1  # normal: only the servo's latch holds it
    assert _still(sim, 1.0) < 1e-6
    assert [x["state"] for x in s.since(n)][-5:] == ["stopped"] * 5
    n = s.count()
    r = s.ask("arm")
    assert r.returncode == 0, r
    assert s.wait(lambda m: m["state"] == "armed", 8.0, n) is not None, s.events()
    d0, d1 = _moves_toward(sim, target)
    assert d1 < 0.2 * d0, f"{d0=} {d1=}"

    assert s.stop() == 0
    samples = [json.loads(x) for x in trajectory.read_text().splitlines()]
    assert {"armed", "stopped"} <= {x["state"] for x in samples}


@pytest.mark.timeout(60, method="thread")
def test_a_stream_target_is_followed_and_one_outside_the_box_withheld(sim, tmp_path, request):
    _home(sim)
    s = _start(request, tmp_path, sim, "--seconds", 40,
               extra='[servo.target]\nsource = "stream"\n')  # fmt: skip
    first = s.wait(lambda m: m["reason"] == "no target yet", 5.0)
    assert first is not None and first["target"] is None and first["state"] == "holding"
    assert _still(sim, 0.3) < 1e-6

    target = [HOME[0], HOME[1] + 0.02, HOME[2], *HOME[3:]]
    publish_target(s.session, TARGET_KEY, T_from_rotvec(target[3:], target[:3]), seq=1)
    d0, d1 = _moves_toward(sim, target)
    assert d1 < 0.2 * d0, f"{d0=} {d1=}: {s.events()}"
    assert s.since()[-1]["target"]["seq"] == 1

    # Above the box (z ≤ 0.55 m): withheld, the arm comes to rest where it is.
    n = s.count()
    publish_target(s.session, TARGET_KEY, T_from_rotvec(HOME[3:], [0.3, -0.2, 0.6]), seq=2)
    m = s.wait(lambda m: (m["target"] or {}).get("seq") == 2 and m["target"]["base"] is None,
               3.0, n)  # fmt: skip
    assert m is not None and m["state"] == "holding", s.since(n)[-1:]
    assert "box" in m["reason"] and "+0.600" in m["reason"], m["reason"]
    assert wait_until(lambda: _at_rest(sim), 2.0, 0.05)
    assert _still(sim, 0.8) < 1e-4
    assert sim.true_pose()[2] < 0.41
    assert s.proc.poll() is None
    assert any("withheld" in e["msg"] and "box" in e.get("reason", "") for e in s.log_lines())

    # And it still takes the next good one.
    publish_target(s.session, TARGET_KEY, T_from_rotvec(HOME[3:], HOME[:3]), seq=3)
    d0, d1 = _moves_toward(sim, HOME)
    assert d1 < 0.2 * d0, f"{d0=} {d1=}"
    assert s.stop() == 0


TARGET = ["0.32", "-0.2", "0.4", "0", "3.14", "0"]


@pytest.mark.timeout(60, method="thread")
def test_bad_input_is_one_line_and_exit_2_with_nothing_started(sim, tmp_path):
    port = free_port()
    good = _config(tmp_path, sim.host, port)
    no_servo = tmp_path / "no-servo.toml"
    no_servo.write_text(good.read_text().split("[servo]")[0] + '[zenoh]\nmode = "peer"\n')
    nobody = free_sim_host()
    cases = [
        (["servo", "--target", *TARGET], "--config: missing"),
        (["servo", "--config", no_servo, "--target", *TARGET], "servo: missing section"),
        (["servo", "--config", good, "--target", *TARGET[:2], "nan", *TARGET[3:]],
         "--target: not finite"),
        (["servo", "--config", good, "--target", *TARGET, "--target-file", tmp_path / "t.toml"],
         "--target and --target-file"),
        (["servo", "--config", _config(tmp_path, sim.host, port + 1, extra="[servo.law]\n"
          "v_max = 0.3\n"), "--target", *TARGET], "servo.law.v_max: 0.3 m/s is over"),
        (["servo", "--config", _config(tmp_path, sim.host, port + 2, limits="horizon_s = 0.4"),
          "--target", *TARGET], "servo.limits.horizon_s: 0.4 s is shorter"),
        (["servo", "arm", "--camera", "nobody", "--connect", f"tcp/127.0.0.1:{port}",
          "--timeout", "0.5"], "no servo answers on tracker/nobody/servo/control"),
    ]  # fmt: skip
    started, clients = _state(sim)["programs_started"], _clients(sim)
    for argv, what in cases:
        r = run_cli(*argv, timeout=30)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and what in lines[0], (argv, r.stderr)
        assert lines[0].startswith("tracker: ")
    # A wrong count is one line too (not argparse's usage).
    r = run_cli("servo", "--config", good, "--target", *TARGET[:5], timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "tracker: servo: --target: expected 6 numbers X Y Z RX RY RZ (m, rad), got "
        + " ".join(map(str, TARGET[:5]))
    ]
    assert _state(sim)["programs_started"] == started
    assert _clients(sim) == clients

    # No controller at the robot host: found out at once, whether the rate is asked of
    # the controller or given (then the robot link's connect timeout, 1 s, bounds it).
    for servo in ("", "frequency_hz = 500"):
        cfg = _config(tmp_path, nobody, free_port(), servo=servo)
        cfg.write_text(cfg.read_text().replace("connect_timeout_s = 10", "connect_timeout_s = 1"))
        t0 = time.monotonic()
        r = run_cli("servo", "--config", cfg, "--target", *TARGET, timeout=30)
        took = time.monotonic() - t0
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and nobody in lines[0], r.stderr
        assert "robot.host" in lines[0] and took < 8.0, (took, lines)
