"""External trigger pulses from a serial port, timestamped on ``time.monotonic_ns()``.

Two ways a pulse arrives (``mode``):

- ``bytes``: every byte received is one pulse (a microcontroller sends one byte per
  exposure it triggers). Its time is when the read returned less the byte's own
  transmission (10 bits at ``baud``: 87 µs at 115200; in a burst, each byte one byte-time
  before the next). What it cannot see: a USB adapter's buffering (an FTDI's latency timer
  is 16 ms by default; set ``/sys/bus/usb-serial/devices/ttyUSB0/latency_timer`` to 1) and
  the sender's own delay.
- ``cts`` / ``dsr``: a rising edge of that modem line, polled at ``poll_hz`` (time: the
  midpoint between the samples around the edge, ± half the poll interval). A real UART or
  USB adapter reports the lines; a pseudo-terminal has none (the read fails, and says so
  in ``last_error``).

A reader thread adds the pulses to a :class:`tracker.trigger.PulseLog`; the frame path asks
:meth:`SerialTrigger.match` for a frame's pulse (a lock held for a few µs). A port that
fails is reopened with backoff (0.1 s doubling to 2 s); pulses keep their numbering.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass

import serial

from tracker.trigger import EdgeDetector, Pulse, PulseLog

log = logging.getLogger("drivers.serial_trigger")

MODES = ("bytes", "cts", "dsr")
#: Reopen backoff: first wait and cap (s).
BACKOFF_S = (0.1, 2.0)
#: How long one read waits for a byte (s): bounds how late the reader sees a close().
READ_WAIT_S = 0.05


@dataclass
class TriggerHealth:
    """``pulses`` seen, ``attached`` to frames; ``connected``, ``reconnects``, ``last_error``."""

    connected: bool = False
    pulses: int = 0
    attached: int = 0
    reconnects: int = 0
    last_error: str | None = None


class SerialTrigger:
    """Pulses on ``port`` (a device path). ``window_s``: how long before a frame's capture
    its pulse may be (:meth:`tracker.trigger.PulseLog.match`)."""

    name = "trigger"

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        mode: str = "bytes",
        window_s: float = 0.02,
        poll_hz: float = 2000.0,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode: one of {', '.join(MODES)}, got {mode!r}")
        self.port_name, self.baud, self.mode = port, int(baud), mode
        self.window_ns = int(window_s * 1e9)
        self._poll_s = 1.0 / poll_hz
        self._byte_ns = int(10e9 / self.baud)  # start bit, 8 data bits, stop bit
        self._lock = threading.Lock()
        self._log = PulseLog()
        self._health = TriggerHealth()
        self._closed = threading.Event()
        self._port: serial.Serial | None = None
        self._thread = threading.Thread(target=self._run, name="serial-trigger", daemon=True)
        self._thread.start()

    def match(self, t_capture_ns: int) -> Pulse | None:
        """The pulse of the frame captured at ``t_capture_ns`` (frames in capture order),
        or None; never blocks beyond the reader's append."""
        with self._lock:
            return self._log.match(t_capture_ns, self.window_ns)

    def pulses(self) -> int:
        """Pulses seen since the start."""
        return self._log.count

    def health(self) -> TriggerHealth:
        h = self._health
        h.pulses, h.attached = self._log.count, self._log.attached
        return h

    def status(self) -> dict:
        """The counters for the daemon's status message."""
        h = self.health()
        return {"port": self.port_name, "mode": self.mode, "connected": h.connected,
                "pulses": h.pulses, "attached": h.attached, "reconnects": h.reconnects,
                "last_error": h.last_error}  # fmt: skip

    def close(self) -> None:
        """Stop the reader (within ~``READ_WAIT_S``), close the port; idempotent."""
        self._closed.set()
        self._thread.join(timeout=2.0)
        self._close_port()

    # ------------------------------------------------------------------ reader

    def _add(self, t_ns: int) -> None:
        with self._lock:
            self._log.add(t_ns)

    def _run(self) -> None:
        backoff = BACKOFF_S[0]
        while not self._closed.is_set():
            if self._port is None and not self._open():
                self._closed.wait(backoff)
                backoff = min(2 * backoff, BACKOFF_S[1])
                continue
            t_open = time.monotonic()
            try:
                if self.mode == "bytes":
                    self._read_bytes()
                else:
                    self._poll_line()
            except (serial.SerialException, OSError) as e:
                why = str(e).splitlines()[0] if str(e) else repr(e)
                if why != self._health.last_error:  # a port that fails alike: said once
                    log.warning("trigger port lost, reopening: %s", why)
                self._health.last_error = why
                self._close_port()
                # A port that failed at once (a pty has no CTS) is retried with backoff too.
                if time.monotonic() - t_open > 1.0:
                    backoff = BACKOFF_S[0]
                self._closed.wait(backoff)
                backoff = min(2 * backoff, BACKOFF_S[1])

    def _read_bytes(self) -> None:
        port = self._port
        while not self._closed.is_set():
            data = port.read(max(1, port.in_waiting))
            t = time.monotonic_ns()
            n = len(data)
            for k in range(n):  # byte k began (n − k) byte-times before the read returned
                self._add(t - (n - k) * self._byte_ns)

    def _poll_line(self) -> None:
        port, edges = self._port, EdgeDetector()
        line = (lambda: port.cts) if self.mode == "cts" else (lambda: port.dsr)
        while not self._closed.wait(self._poll_s):
            level = line()
            t_edge = edges.sample(time.monotonic_ns(), level)
            if t_edge is not None:
                self._add(t_edge)

    def _open(self) -> bool:
        try:
            self._port = serial.Serial(self.port_name, self.baud, timeout=READ_WAIT_S,
                                       exclusive=True)  # fmt: skip
        except (serial.SerialException, OSError, ValueError) as e:
            first = self._health.last_error is None or self._health.connected
            self._health.last_error = str(e).splitlines()[0] if str(e) else repr(e)
            if first:
                log.warning("trigger port not open, retrying: %s", self._health.last_error)
            return False
        if self._health.last_error is not None:
            self._health.reconnects += 1
        self._health.connected = True
        return True

    def _close_port(self) -> None:
        port, self._port = self._port, None
        self._health.connected = False
        if port is not None:
            with contextlib.suppress(OSError, serial.SerialException):  # gone already
                port.close()
