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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import zenoh

from drivers.zenoh_io import session_config
from tracker.checks import Refusals
from tracker.schema import MAX_MESSAGE_BYTES, decode, encode, pose_from_payload
from tracker.servo.targets import BASE, MarkPose, Target, target_from_message, target_message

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


class MarkSubscriber:
    """The newest ``ok`` base-frame pose of another tracked mark (its ``tracker.pose/1``
    on ``key``), for targets relative to it (``frame = "tool:<camera>"``).

    Invalid messages are refused and counted (``refused``); poses that are not ``ok``
    or not in the base frame are skipped (the mark's daemon needs the extrinsics).
    ``latest()`` is a :class:`tracker.servo.targets.MarkPose` or None. Its capture time
    is the other daemon's monotonic clock: the same host's, or hosts kept in step
    (PTP/chrony) — the age check in ``resolve`` relies on it.
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.key = key
        self.refused = 0
        self._lock = threading.Lock()
        self._latest: MarkPose | None = None
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        pose, problem = pose_from_payload(sample.payload.to_bytes())
        if pose is None:
            with self._lock:
                self.refused += 1
            log.debug("mark pose refused", extra={"fields": {"key": self.key, "error": problem}})
            return
        T = pose.T_base_tool
        if str(pose.status) != "ok" or T is None:
            return
        with self._lock:
            self._latest = MarkPose(np.array(T, dtype=np.float64), pose.t_capture_ns, pose.seq)

    def latest(self) -> MarkPose | None:
        with self._lock:
            return self._latest

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()


#: The words the servo's control key takes.
CONTROL_WORDS = ("arm", "stop")


class ServoControl:
    """A queryable on ``key`` (``<p>/<cell>/servo/control``): a query whose payload is
    ``arm`` or ``stop`` calls ``handle(word)`` and gets its answer (one line) back;
    anything else is answered with an error and never reaches ``handle``."""

    def __init__(self, session: zenoh.Session, key: str, handle: Callable[[str], str]) -> None:
        self.key = key
        self._handle = handle
        self._q = session.declare_queryable(key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        word = raw.decode("utf-8", "replace").strip().lower()[:16]
        if word not in CONTROL_WORDS:
            query.reply_err(f"unknown command {word!r}: {' or '.join(CONTROL_WORDS)}".encode())
            return
        try:
            answer = self._handle(word)
        except Exception as e:  # the loop's trouble is the answer, not a crash here
            query.reply_err(f"{word}: {e!r}".encode())
            return
        query.reply(self.key, answer.encode())

    def close(self) -> None:
        q, self._q = self._q, None
        if q is not None:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()


def ask_servo(connect: Sequence[str], key: str, word: str, timeout_s: float) -> str | None:
    """Send ``word`` to a servo's control key from a session connected to ``connect``;
    its answer, an ``error: …`` line, or None when no servo answered within ``timeout_s``."""
    with zenoh.open(session_config("peer", (), tuple(connect), False)) as session:
        for reply in session.get(key, payload=word.encode(), timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes().decode("utf-8", "replace")
            return "error: " + reply.err.payload.to_bytes().decode("utf-8", "replace")
    return None
