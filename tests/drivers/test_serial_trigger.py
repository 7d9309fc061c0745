"""The trigger input on a real pseudo-terminal through real pyserial: each byte written
is a pulse, stamped on time.monotonic_ns() and attached to the frame it belongs to."""

from __future__ import annotations

import os
import time

from helpers import wait_until
from serial_helpers import pty_pair

from drivers.serial_trigger import SerialTrigger

MS = 1_000_000


def test_bytes_are_pulses_stamped_when_they_arrive():
    with pty_pair() as pty:
        trig = SerialTrigger(pty.name, 115200, "bytes", window_s=0.02)
        try:
            assert wait_until(lambda: trig.health().connected)
            sent = []
            for _ in range(20):
                sent.append(time.monotonic_ns())
                os.write(pty.master, b"T")
                time.sleep(0.02)
            assert wait_until(lambda: trig.pulses() == 20)
            stamped = [p.t_ns for p in trig._log._pulses]
            # a frame 1 ms after each pulse as stamped gets it (the stamp's own delay is
            # the reader thread's wake-up, asserted loosely below: this VM is shared)
            got = [trig.match(t + 1 * MS) for t in stamped]
        finally:
            trig.close()
    assert [p.seq for p in got] == list(range(20))
    for p, t in zip(got, sent, strict=True):
        # one byte-time (87 µs) before its arrival, which is after it was sent
        assert t - 100_000 <= p.t_ns <= t + 50 * MS
    assert trig.health().attached == 20


def test_a_burst_is_one_pulse_per_byte_a_byte_time_apart():
    with pty_pair() as pty:
        trig = SerialTrigger(pty.name, 9600, "bytes")
        try:
            assert wait_until(lambda: trig.health().connected)
            os.write(pty.master, b"abcd")
            assert wait_until(lambda: trig.pulses() == 4)
            t_last = time.monotonic_ns()
            pulses = [trig.match(t_last)]
        finally:
            trig.close()
    assert pulses[0].seq == 3  # the newest one
    assert trig._byte_ns == 10 * 10**9 // 9600


def test_frames_get_the_pulse_before_them_and_none_without_one():
    with pty_pair() as pty:
        trig = SerialTrigger(pty.name, 115200, "bytes", window_s=0.015)
        try:
            assert wait_until(lambda: trig.health().connected)
            os.write(pty.master, b"x")
            time.sleep(0.1)
            os.write(pty.master, b"x")
            assert wait_until(lambda: trig.pulses() == 2)
            t0, t1 = (p.t_ns for p in trig._log._pulses)  # as the reader stamped them
            assert t1 - t0 > 40 * MS
            first = trig.match(t0 + 5 * MS)
            between = trig.match(t0 + 20 * MS)  # pulse 0 is 20 ms back, pulse 1 to come
            second = trig.match(t1 + 5 * MS)
        finally:
            trig.close()
    assert (first.seq, between, second.seq) == (0, None, 1)


def test_a_line_without_modem_signals_says_so_and_keeps_trying():
    with pty_pair() as pty:
        trig = SerialTrigger(pty.name, 115200, "cts")
        try:
            assert wait_until(lambda: trig.health().last_error is not None, timeout=2.0)
            s = trig.status()
            t0 = time.monotonic()
        finally:
            trig.close()
        assert time.monotonic() - t0 < 0.5
    assert s["mode"] == "cts" and "ioctl" in s["last_error"] and s["pulses"] == 0


def test_a_vanished_port_is_reopened(tmp_path):
    link = tmp_path / "ttyTRIG"
    trig = SerialTrigger(str(link), 115200, "bytes")
    try:
        with pty_pair() as first:
            os.symlink(first.name, link)
            assert wait_until(lambda: trig.health().connected, timeout=3.0)
            os.write(first.master, b"1")
            assert wait_until(lambda: trig.pulses() == 1)
            os.unlink(link)
        assert wait_until(lambda: not trig.health().connected, timeout=2.0)
        with pty_pair() as second:
            os.symlink(second.name, link)
            assert wait_until(lambda: trig.health().connected, timeout=4.0)
            os.write(second.master, b"2")
            assert wait_until(lambda: trig.pulses() == 2)
    finally:
        trig.close()
    assert trig.health().reconnects >= 1
