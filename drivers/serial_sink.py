"""A serial port as a pose sink: each pose as a 96-byte frame (:mod:`tracker.serial_frame`,
``docs/serial-protocol.md``), at most ``rate_hz`` per second, the newest one winning.

The frame path only hands the message to a one-slot mailbox (:meth:`SerialSink.publish_pose`:
a lock, an assignment, a notify); a writer thread encodes and writes it. A message still in
the mailbox when a newer one comes is replaced and counted: ``rate_limited`` while the
writer waits for its next slot (by design), ``dropped`` while it is busy or the port is
down (the device is behind, or absent). A frame that the device took only in part is
finished before the next one starts, so the byte stream stays frame-aligned while the
port stays open; a write that fails (the port vanished: EIO, ENODEV) closes the port, and
the writer reopens it with exponential backoff (0.1 s doubling to 2 s) for as long as the
sink lives. The port is opened and configured (baud, 8N1, raw, exclusive) by pyserial; the
writes go to its file descriptor with ``select`` and ``os.write``, because pyserial's own
``write`` cannot say how much of a frame went out before its timeout (POSIX only).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import threading
import time
from dataclasses import dataclass

import serial

from drivers.protocols import SinkHealth
from tracker.serial_frame import encode_pose

log = logging.getLogger("drivers.serial")

#: How long one wait for the device to take bytes lasts (s): bounds how late the writer
#: sees a close().
WRITE_WAIT_S = 0.05
#: Reopen backoff: first wait and cap (s).
BACKOFF_S = (0.1, 2.0)


@dataclass
class SerialSinkHealth(SinkHealth):
    """:class:`SinkHealth` (``published``: frames written whole) and the serial side:
    ``dropped`` (poses replaced or discarded because the device was behind or the port
    down), ``rate_limited`` (poses replaced while waiting for the rate limit's next
    slot), ``partial`` (writes the device took only part of, finished later),
    ``reconnects``, ``bytes_written``."""

    connected: bool = False
    dropped: int = 0
    rate_limited: int = 0
    partial: int = 0
    reconnects: int = 0
    bytes_written: int = 0


class SerialSink:
    """A :class:`drivers.protocols.PoseSink` writing frames to ``port`` (a device path).

    ``rate_hz``: the most frames per second written (``None``: as fast as poses come and
    the line carries). The writer starts at construction and opens the port itself: an
    absent device is reported in :meth:`health` (``connected`` False, ``last_error``) and
    retried, never raised."""

    name = "serial"

    def __init__(self, port: str, baud: int = 115200, rate_hz: float | None = None) -> None:
        self.port_name, self.baud = port, int(baud)
        self._period_ns = 0 if not rate_hz else int(1e9 / rate_hz)
        self._health = SerialSinkHealth()
        self._cond = threading.Condition()
        self._slot: dict | None = None
        self._waiting_rate = False  # the writer holds off for the rate limit (under _cond)
        self._closed = False
        self._port: serial.Serial | None = None
        self._thread = threading.Thread(target=self._run, name="serial-sink", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ frame path

    def publish_pose(self, message: dict, payload: bytes) -> None:
        """Hand ``message`` to the writer; never blocks (the JSON ``payload`` is unused)."""
        with self._cond:
            if self._slot is not None:
                if self._waiting_rate:
                    self._health.rate_limited += 1
                else:
                    self._health.dropped += 1
            self._slot = message
            self._cond.notify()

    def publish_status(self, status: dict) -> None:
        """Nothing: the serial line carries poses only."""

    def publish_robot(self, robot: dict) -> None:
        """Nothing: the serial line carries poses only."""

    def health(self) -> SerialSinkHealth:
        return self._health

    def status(self) -> dict:
        """The counters for the daemon's status message."""
        h = self._health
        return {
            "port": self.port_name, "connected": h.connected, "written": h.published,
            "dropped": h.dropped, "rate_limited": h.rate_limited, "partial": h.partial,
            "reconnects": h.reconnects, "errors": h.errors, "last_error": h.last_error,
        }  # fmt: skip

    def close(self) -> None:
        """Stop the writer (within ~``WRITE_WAIT_S``), close the port; idempotent."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)
        self._close_port()

    # ------------------------------------------------------------------ writer

    def _take(self, timeout: float) -> dict | None:
        """The newest message, waiting up to ``timeout`` s for one."""
        with self._cond:
            if self._slot is None and not self._closed:
                self._cond.wait(timeout)
            msg, self._slot = self._slot, None
            return msg

    def _hold_for_rate(self, until_ns: int) -> bool:
        """Wait for the rate limit's next slot (newer messages replace the one held);
        False if closed meanwhile."""
        with self._cond:
            self._waiting_rate = True
            try:
                while not self._closed and (left := until_ns - time.monotonic_ns()) > 0:
                    self._cond.wait(left / 1e9)
            finally:
                self._waiting_rate = False
            return not self._closed

    def _run(self) -> None:
        backoff, next_ns, pending = BACKOFF_S[0], 0, b""
        while not self._closed:
            if self._port is None:
                if not self._open():
                    self._discard_while_down(backoff)
                    backoff = min(2 * backoff, BACKOFF_S[1])
                    continue
                backoff, pending = BACKOFF_S[0], b""
            try:
                if pending:
                    pending = self._write_some(pending)
                    if pending:
                        continue  # the device is stalled: newer poses replace (dropped)
                    self._health.published += 1
                msg = self._take(0.1)
                if msg is None:
                    continue
                if self._period_ns and time.monotonic_ns() < next_ns:
                    with self._cond:  # the held message goes back: the newest wins
                        if self._slot is None:
                            self._slot = msg
                        else:
                            self._health.rate_limited += 1
                    if not self._hold_for_rate(next_ns):
                        break
                    msg = self._take(0.0)
                    if msg is None:
                        continue
                next_ns = time.monotonic_ns() + self._period_ns
                frame = encode_pose(msg)
                pending = self._write_some(frame)
                if pending:
                    self._health.partial += 1
                else:
                    self._health.published += 1
            except OSError as e:  # the port vanished (EIO, ENODEV) or refused the write
                self._lost(e)
            except Exception as e:  # a message the codec refuses must not end the writer
                self._health.errors += 1
                self._health.last_error = f"encode: {e!r}"

    def _write_some(self, data: bytes) -> bytes:
        """Write as much of ``data`` as the device takes within ``WRITE_WAIT_S``; the rest."""
        fd = self._port.fileno()
        deadline = time.monotonic() + WRITE_WAIT_S
        while data:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            _, ready, err = select.select([], [fd], [fd], left)
            if err:
                raise OSError(errno.EIO, "the port reports an error")
            if not ready:
                break
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                continue
            self._health.bytes_written += n
            data = data[n:]
        return data

    def _open(self) -> bool:
        try:
            self._port = serial.Serial(
                self.port_name, self.baud, timeout=0, write_timeout=0, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as e:
            first = self._health.last_error is None or self._health.connected
            self._health.last_error = str(e).splitlines()[0] if str(e) else repr(e)
            if first:
                log.warning("serial port not open, retrying: %s", self._health.last_error)
            return False
        was = self._health.last_error is not None
        self._health.connected = True
        if was:
            self._health.reconnects += 1
            log.info("serial port open again: %s", self.port_name)
        return True

    def _discard_while_down(self, wait_s: float) -> None:
        """Wait ``wait_s`` (or until closed); what comes meanwhile is dropped."""
        deadline = time.monotonic() + wait_s
        while not self._closed and (left := deadline - time.monotonic()) > 0:
            if self._take(left) is not None:
                with self._cond:  # publish_pose counts under it too
                    self._health.dropped += 1

    def _lost(self, e: OSError) -> None:
        self._health.errors += 1
        self._health.last_error = f"write: {e.strerror or e}"
        log.warning("serial port lost, reopening: %s", self._health.last_error)
        self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        self._health.connected = False
        if port is not None:
            with contextlib.suppress(OSError, serial.SerialException):  # gone already
                port.close()
