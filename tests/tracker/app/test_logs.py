import json
import logging

from tracker.app.logs import event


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
