"""`tracker record` onto a disk that stops taking data: it stops at once, says so in one
line naming the recording (exit 2), and what it wrote before stays a valid recording."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
import time

from helpers import run_cli


def _small_files_only() -> None:
    # In the child: no file may grow past 64 kB — a write beyond it fails as on a full
    # disk (EFBIG instead of ENOSPC); SIGXFSZ ignored so the write fails, not the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))


def test_a_disk_that_stops_taking_frames_stops_the_recording_in_one_line(tmp_path, small_recording):
    cfg = tmp_path / "rec.toml"
    cfg.write_text(
        f'[camera]\nname = "r"\ndriver = "replay"\n[camera.replay]\npath = "{small_recording}"\n'
        "loop = true\n[marker]\n[zenoh]\nlisten = []\n"
    )
    out = tmp_path / "session"
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "tracker.app.cli", "record", "--config", str(cfg),
         "--out", str(out), "--seconds", "30"],
        capture_output=True, text=True, timeout=60, preexec_fn=_small_files_only,
    )  # fmt: skip
    elapsed = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    line = p.stderr.strip().splitlines()[-1]  # after the progress lines
    assert line.startswith(f"tracker: {out}: recording stopped before its first frame: "), line
    assert "cannot write" in line, line
    assert elapsed < 20, elapsed  # not the 30 s asked for: it stopped at the first failure
    # Each PNG is larger than 64 kB, so no frame was written: the folder says so in one line.
    q = run_cli("inspect", out)
    assert q.returncode == 2 and q.stderr.strip() == f"tracker: {out / 'frames.jsonl'}: no frames"
