"""The closed loop in simulation, through the real command: `tracker demo --closed-loop`.

The UR simulator (its own process, the real ur-rtde talking to it) reports its TCP with
5 mm / 1° of kinematic error; a rendered camera sees the mark where the TCP truly is;
the daemon measures it, the streaming process servoes. The target is taught by vision
at the start pose, the arm put 5 cm / 10° away; the run must bring the TRUE tool back
within 0.5 mm / 0.2° of that vision-measured target — while the arm's own reported
pose misses it by about the kinematic error (what moving by the robot's reckoning
would have left).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from helpers import REPO, free_port

HOST = "127.0.0.251"  # the demo test has .250; the simulator tests count from .20


@pytest.mark.timeout(150, method="thread")
def test_the_tool_converges_on_the_vision_target_despite_the_kinematic_error(tmp_path):
    out, plot, traj = tmp_path / "result.json", tmp_path / "loop.png", tmp_path / "loop.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "demo", "--closed-loop", "--host", HOST,
         "--port", str(free_port()), "--json", out, "--plot", plot, "--trajectory", traj],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=140)
    except subprocess.TimeoutExpired:
        proc.terminate()  # SIGTERM: the demo stops its simulator (a kill would leave it)
        stdout, stderr = proc.communicate(timeout=20)
    p = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    assert out.is_file(), p.stderr[-3000:]
    r = json.loads(out.read_text())
    start, end = r["start_vs_target"], r["final_true_vs_target"]
    assert start["mm"] == pytest.approx(50.0, abs=0.01)
    assert start["deg"] == pytest.approx(10.0, abs=0.01)
    # The bound, against the simulator's truth.
    assert end["mm"] <= 0.5 and end["deg"] <= 0.2, (end, p.stdout)
    assert r["converged"] and r["settling_s"] is not None
    # By its own reckoning the arm is about the kinematic error away from the target:
    # an open-loop move to the target would have missed by that much.
    rep = r["final_reported_vs_target"]
    assert 3.5 <= rep["mm"] <= 6.5 and 0.7 <= rep["deg"] <= 1.3, rep
    assert p.returncode == 0, p.stderr[-3000:]
    assert "end: true tool vs target" in p.stdout and "converged: yes" in p.stdout
    # The streaming process ran at the controller's rate and nothing stopped it.
    report = r["report"]
    assert report["latched"] is None and report["controller"]["state"] == "armed"
    assert report["cycle_rate_hz"] > 300 and report["commands"]["speed"] > 500
    assert report["capture_latency_ms"]["n"] > 20
    # The trajectory: the loop's estimate and the truth side by side, ending inside.
    samples = [json.loads(line) for line in traj.read_text().splitlines()]
    assert len(samples) >= 10
    assert samples[-1]["true_error_mm"] <= 0.5 and samples[-1]["error_mm"] <= 0.5
    assert max(s["v_mm_s"] for s in samples) <= 1e3 * 0.1 + 1e-6  # the law's v_max
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
