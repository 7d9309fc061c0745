"""The servo's Zenoh side: targets in (``tracker.target/1`` on ``<p>/<cell>/target``),
its status out (``tracker.servo/1`` on ``<p>/<cell>/servo``).

Keys come from :func:`tracker.servo.messages.servo_keys`; sessions from
:func:`drivers.zenoh_io.session_config`. Nothing here blocks the control loop: the
subscriber keeps only the newest valid target (a slot read under a lock), the publisher
puts with congestion control DROP and counts a refusal instead of raising.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from tracker.checks import Refusals
from tracker.schema import MAX_MESSAGE_BYTES, decode, encode
from tracker.servo.targets import BASE, Target, target_from_message, target_message

log = logging.getLogger("drivers.zenoh_servo")


@dataclass
class TargetHealth:
    """received: valid targets taken; refused: messages refused (not strict JSON, over
    the size limit, not ``tracker.target/1``); last_error: why the last one was."""

    received: int = 0
    refused: int = 0
    last_error: str | None = None


class TargetSubscriber:
    """The newest valid target on ``key``.

    Every payload is decoded strictly and read by
    :func:`tracker.servo.targets.target_from_message`; a bad one is refused — counted
    (``health().refused``), logged the first time and then once per 10 s with the count
    since — and never replaces the target held. ``on_target(target)`` is called for each
    valid one, on Zenoh's callback thread: keep it short (put it in a slot). ``latest()``
    is the newest, or None before the first.
    """

    def __init__(
        self, session: zenoh.Session, key: str, on_target: Callable[[Target], None] | None = None
    ) -> None:
        self.key = key
        self._on_target = on_target
        self._lock = threading.Lock()
        self._latest: Target | None = None
        self._health = TargetHealth()
        self._refusals = Refusals()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if len(sample.payload) > MAX_MESSAGE_BYTES:
            self._refuse(f"a payload over {MAX_MESSAGE_BYTES} bytes")
            return
        try:
            target = target_from_message(decode(sample.payload.to_bytes()))
        except ValueError as e:
            self._refuse(str(e))
            return
        with self._lock:
            self._latest = target
            self._health.received += 1
        if self._on_target is not None:
            self._on_target(target)

    def _refuse(self, problem: str) -> None:
        with self._lock:
            self._health.refused += 1
            self._health.last_error = problem
            n = self._refusals.refuse(problem, time.monotonic_ns())
        if n is not None:  # the first of a burst, then one line per interval
            log.warning("target refused", extra={"fields": {
                "key": self.key, "error": problem, "refused_since_last": n,
                "refused": self._refusals.count}})  # fmt: skip

    def latest(self) -> Target | None:
        """The newest valid target, None before the first."""
        with self._lock:
            return self._latest

    def health(self) -> TargetHealth:
        """A copy of the counters."""
        with self._lock:
            h = self._health
            return TargetHealth(h.received, h.refused, h.last_error)

    def close(self) -> None:
        """Undeclare the subscription (idempotent)."""
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):  # a closed session: it is gone already
                sub.undeclare()


class ServoPublisher:
    """Puts ``tracker.servo/1`` messages on ``key``; never blocks (congestion control
    DROP), a put Zenoh refuses is counted in ``errors`` (``last_error``), not raised."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self.errors = 0
        self.published = 0
        self.last_error: str | None = None
        self._pub = session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )

    def publish(self, message: dict) -> bool:
        """Put one message (from :func:`tracker.servo.messages.servo_message`); True if
        sent. A message that is not JSON (NaN) is an error too: never a raise in the loop."""
        if self._pub is None:
            return False
        try:
            self._pub.put(encode(message))
        except (zenoh.ZError, ValueError, TypeError) as e:
            self.errors += 1
            self.last_error = str(e)
            return False
        self.published += 1
        return True

    def close(self) -> None:
        """Undeclare the publisher (idempotent)."""
        pub, self._pub = self._pub, None
        if pub is not None:
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()


def publish_target(
    session: zenoh.Session,
    key: str,
    T_frame_tool: np.ndarray,
    frame: str = BASE,
    seq: int = 0,
    t_ns: int | None = None,
) -> dict:
    """Put one ``tracker.target/1`` (both pose forms) on ``key``, for tests and tools;
    ``t_ns`` defaults to now (``time.monotonic_ns()``). Returns the message sent."""
    msg = target_message(T_frame_tool, frame, seq, time.monotonic_ns() if t_ns is None else t_ns)
    session.put(key, encode(msg), encoding=zenoh.Encoding.APPLICATION_JSON)
    return msg
