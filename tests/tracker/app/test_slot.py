import threading
import time

from tracker.app.slot import LatestSlot


def test_the_newest_item_wins_and_replacing_counts_as_a_drop():
    s = LatestSlot()
    assert s.put(1) is False
    assert s.put(2) is True  # 1 was never taken
    assert s.take(0.0) == 2
    assert s.take(0.01) is None


def test_take_waits_for_a_producer():
    s = LatestSlot()
    threading.Timer(0.05, s.put, args=("frame",)).start()
    t0 = time.monotonic()
    assert s.take(2.0) == "frame"
    assert time.monotonic() - t0 < 1.0


def test_close_wakes_the_consumer_and_keeps_the_last_item():
    s = LatestSlot()
    s.put("last")
    s.close()
    assert s.closed and s.take(1.0) == "last"
    s = LatestSlot()
    threading.Timer(0.05, s.close).start()
    t0 = time.monotonic()
    assert s.take(5.0) is None
    assert time.monotonic() - t0 < 1.0
