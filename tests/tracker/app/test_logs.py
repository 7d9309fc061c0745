import json
import logging
import os
import subprocess
import sys
import threading

from tracker.app import logs as logs_mod
from tracker.app.logs import JsonFormatter, QueuedWriter, Summarised, event


def test_daemon_events_are_json_lines_with_their_fields(json_log):
    event(logging.getLogger("tracker.daemon"), "warning", "camera lost", backoff_s=0.2)
    rec = json.loads(json_log.getvalue().splitlines()[-1])
    assert rec["level"] == "warning" and rec["logger"] == "tracker.daemon"
    assert rec["msg"] == "camera lost" and rec["backoff_s"] == 0.2
    assert rec["t"].endswith("+00:00")


def test_a_library_logging_through_stdlib_lands_in_the_same_stream(json_log):
    try:
        raise ValueError("bad packet")
    except ValueError:
        logging.getLogger("some.driver").exception("read failed")
    rec = json.loads(json_log.getvalue().splitlines()[-1])
    assert rec["logger"] == "some.driver" and rec["level"] == "error"
    assert rec["error"] == "ValueError: bad packet"


def test_below_the_level_nothing_is_written(json_log):
    event(logging.getLogger("tracker.daemon"), "debug", "noise")
    assert "noise" not in json_log.getvalue()


# ---------------------------------------------------------------- never blocking


def _pipe(size: int = 4096) -> tuple[int, int]:
    """A pipe whose buffer is one page: it is full after a dozen lines."""
    import fcntl

    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, size)
    return r, w


def _emit_all(handler: logging.Handler, n: int) -> threading.Thread:
    log = logging.getLogger("test.flood")

    def flood() -> None:
        for i in range(n):
            handler.handle(log.makeRecord(log.name, logging.INFO, __file__, 0, "line %d", (i,),
                                          None))  # fmt: skip

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    return th


def test_a_pipe_nobody_reads_costs_lines_not_the_caller_and_the_loss_is_reported():
    r, w = _pipe()
    h = QueuedWriter(w, capacity=100)
    h.setFormatter(JsonFormatter())
    try:
        th = _emit_all(h, 5000)
        th.join(timeout=30)
        # A blocking handler would sit in write() forever once the 4 KiB were full.
        assert not th.is_alive(), "the logging call blocked on the full pipe"
        assert h.dropped > 4000 and h.lost == h.dropped
        # The reader comes back: the loss is said, then what was queued is written.
        got: list[str] = []

        def read() -> None:
            with os.fdopen(r, "r") as f:
                got.extend(f)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert h.flush(10.0)
    finally:
        h.close()  # closes the write end: the reader sees the end
    reader.join(timeout=10)
    msgs = [json.loads(x)["msg"] for x in got]
    reports = [json.loads(x) for x, m in zip(got, msgs, strict=True) if m == "log lines lost"]
    # Each report says how many went since the previous one, before the next line.
    assert reports and sum(x["lost"] for x in reports) == h.dropped
    assert all(x["level"] == "warning" for x in reports) and "line 0" in msgs
    # Every line is either written or counted as lost.
    assert len(msgs) - len(reports) + h.lost == 5000


def test_a_full_disk_counts_failed_writes_and_never_raises():
    fd = os.open("/dev/full", os.O_WRONLY)
    h = QueuedWriter(fd)
    h.setFormatter(JsonFormatter())
    try:
        th = _emit_all(h, 300)
        th.join(timeout=30)
        assert not th.is_alive()
        assert h.flush(5.0)
        assert h.failed == 300 and h.lost == 300 and "ENOSPC" not in (h.last_error or "x")
        assert "No space left" in h.last_error
    finally:
        h.close()


def test_configure_without_a_stream_writes_to_stderr_through_the_queue(tmp_path):
    code = (
        "import logging, sys\n"
        "from tracker.app import logs\n"
        "h = logs.configure('info')\n"
        "assert isinstance(h, logs.QueuedWriter)\n"
        "logs.event(logging.getLogger('x'), 'info', 'hello', n=1)\n"
        "import threading\n"
        "t = threading.Thread(target=lambda: 1 / 0, name='worker'); t.start(); t.join()\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in p.stderr.splitlines()]
    assert lines[0]["msg"] == "hello" and lines[0]["n"] == 1
    # A thread's uncaught exception is a log line too (not a traceback on raw stderr).
    crash = lines[1]
    assert crash["msg"] == "uncaught exception" and crash["thread"] == "worker"
    assert "ZeroDivisionError" in crash["error"] and "Traceback" in crash["traceback"]


def test_with_stderr_on_a_full_disk_a_program_still_exits_promptly(tmp_path):
    code = (
        "import logging\n"
        "from tracker.app import logs\n"
        "logs.configure('info')\n"
        "for i in range(20000):\n"
        "    logs.event(logging.getLogger('x'), 'info', 'line', i=i)\n"
        "print(logs.lost())\n"
    )
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-c", code], stdout=subprocess.PIPE,
                           stderr=full, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0
    assert int(p.stdout) > 0  # every line failed or was dropped, and was counted


# ---------------------------------------------------------------- summarised


def test_a_repeating_warning_is_logged_once_then_summarised(json_log, monkeypatch):
    now = [100.0]
    monkeypatch.setattr(logs_mod.time, "monotonic", lambda: now[0])
    s = Summarised(logging.getLogger("tracker.daemon"), "warning", "bad frame skipped", 10.0)
    for seq in range(50):
        s.add(seq=seq, error="boom")
        now[0] += 0.1  # 50 frames in 5 s: no summary yet
    lines = [json.loads(x) for x in json_log.getvalue().splitlines()]
    assert len(lines) == 1 and lines[0]["count"] == 1 and lines[0]["seq"] == 0
    assert lines[0]["next_summary_s"] == 10.0
    now[0] += 5.5
    s.tick()  # over 10 s after the first: one line for the 49 since
    lines = [json.loads(x) for x in json_log.getvalue().splitlines()]
    assert len(lines) == 2 and lines[1]["count"] == 49 and lines[1]["total"] == 50
    assert lines[1]["seq"] == 49
    s.tick()
    assert len(json_log.getvalue().splitlines()) == 2  # nothing pending, nothing logged
