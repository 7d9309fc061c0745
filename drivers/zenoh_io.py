"""Zenoh transport for the tracker, both halves: session set-up, the daemon's publisher
(a :class:`drivers.protocols.PoseSink`) and the client that receives its poses.

Keys (``<p>`` the key prefix, default ``tracker``; ``<cam>`` the camera name; built by
:func:`tracker.schema.keys`): ``<p>/<cam>/pose`` (one ``tracker.pose/1`` JSON per frame,
congestion control DROP), ``<p>/<cam>/status`` (periodic ``tracker.status/1``), liveliness
token ``<p>/<cam>/alive`` (the daemon holds it while poses flow), queryables
``<p>/<cam>/pose/latest`` (an error reply instead of a stale pose) and
``<p>/<cam>/calibration``.

The client never queues without bound and never waits without a timeout: ``poses()``
hands out the newest pose (or every pose through a bounded queue, counting what it
drops) and raises :class:`TrackerUnavailable` when the daemon is silent or its
liveliness token goes; queries retry until their timeout, then raise the same.

The client trusts no publisher: every payload is decoded strictly and validated
(:func:`tracker.schema.pose_from_payload`) before it becomes a :class:`Pose`; one that
does not is skipped, counted (``PoseStream.invalid``, ``TrackerClient.invalid``) and
logged (the first, then once per 10 s with the count), and never raises.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
import weakref
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import replace

import zenoh

from drivers.protocols import RobotHealth, RobotState, SinkHealth
from tracker.checks import Refusals
from tracker.schema import (
    DEFAULT_ENDPOINT,
    DEFAULT_PREFIX,
    MAX_MESSAGE_BYTES,
    Pose,
    decode,
    keys,
    pose_from_payload,
    robot_pose_from_message,
)
from tracker.timing import DevicePoses, PoseAt, PoseHistory


class TrackerPublisher:
    """Everything the daemon puts on Zenoh for one camera: a :class:`PoseSink`."""

    name = "zenoh"

    def __init__(
        self,
        config: zenoh.Config,
        camera: str,
        calibration: dict,
        key_prefix: str = DEFAULT_PREFIX,
        alive: bool = True,
    ) -> None:
        self.session = zenoh.open(config)
        try:
            self._declare(camera, calibration, key_prefix, alive)
        except BaseException:
            self.session.close()  # never a session left open by a half-built publisher
            raise

    def _declare(self, camera: str, calibration: dict, key_prefix: str, alive: bool) -> None:
        self.keys = keys(key_prefix, camera)
        json_enc = zenoh.Encoding.APPLICATION_JSON
        self._pose = self.session.declare_publisher(
            self.keys["pose"],
            encoding=json_enc,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._status = self.session.declare_publisher(self.keys["status"], encoding=json_enc)
        self._robot = self.session.declare_publisher(self.keys["robot"], encoding=json_enc)
        self._lock = threading.Lock()
        self._token_lock = threading.Lock()  # never held by a Zenoh callback
        self._token = None
        #: Serve ``pose/latest`` only while the newest pose is at most this old (s; None:
        #: any age): the daemon sets it to its watchdog's bound.
        self.stale_after_s: float | None = None
        self._latest: bytes | None = None
        self._latest_ns = 0  # monotonic ns when _latest was published
        self.set_alive(alive)
        self._calibration = json.dumps(calibration).encode()
        self._q_latest = self.session.declare_queryable(
            self.keys["latest"], self._on_latest, complete=True
        )
        self._q_calib = self.session.declare_queryable(
            self.keys["calibration"], self._on_calibration, complete=True
        )
        self._health = SinkHealth()

    @property
    def alive(self) -> bool:
        """Whether the liveliness token is declared."""
        return self._token is not None

    def set_alive(self, alive: bool) -> None:
        """Declare the liveliness token (``<p>/<cam>/alive``) or withdraw it; a
        subscriber sees a PUT or a DELETE. While it is withdrawn ``pose/latest`` answers
        an error instead of the pose (the pose stream has stopped)."""
        with self._token_lock:
            if alive and self._token is None:
                self._token = self.session.liveliness().declare_token(self.keys["alive"])
            elif not alive and self._token is not None:
                token, self._token = self._token, None
                token.undeclare()

    def _on_latest(self, query: zenoh.Query) -> None:
        alive = self._token is not None
        with self._lock:
            payload = self._latest
            age_s = (time.monotonic_ns() - self._latest_ns) / 1e9
        bound = self.stale_after_s
        if payload is None:
            query.reply_err(b'{"error": "no pose yet"}')
        elif not alive or (bound is not None and age_s > bound):
            # Never an old pose as if it were current: say how old the newest one is.
            why = "stalled" if not alive else "stale"
            err = {"error": f"{why}: the newest pose is {age_s:.3f} s old", "age_s": age_s}
            query.reply_err(json.dumps(err).encode())
        else:
            # Reply on our own key, so a wildcard query can tell the cameras apart.
            query.reply(self.keys["latest"], payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_calibration(self, query: zenoh.Query) -> None:
        query.reply(
            self.keys["calibration"], self._calibration, encoding=zenoh.Encoding.APPLICATION_JSON
        )

    def publish_pose(self, message: dict, payload: bytes) -> None:
        """Publish one pose (its JSON ``payload``; never blocks: DROP under congestion)."""
        with self._lock:
            self._latest, self._latest_ns = payload, time.monotonic_ns()
        if self._put(self._pose, payload):
            self._health.published += 1

    def publish_status(self, status: dict) -> None:
        self._put(self._status, json.dumps(status).encode())

    def publish_robot(self, robot: dict) -> None:
        self._put(self._robot, json.dumps(robot).encode())

    def _put(self, publisher: zenoh.Publisher, payload: bytes) -> bool:
        """Put, counting a refusal as an error instead of raising; True if sent."""
        try:
            publisher.put(payload)
        except zenoh.ZError as e:
            self._health.errors += 1
            self._health.last_error = str(e)
            return False
        return True

    def health(self) -> SinkHealth:
        return self._health

    def has_subscribers(self) -> bool:
        return bool(self._pose.matching_status.matching)

    def close(self) -> None:
        """Undeclare everything (the token first) and close the session; idempotent.
        An entity that fails to undeclare does not keep the session open."""
        with self._token_lock:
            token, self._token = self._token, None
        ents = (token, self._q_latest, self._q_calib, self._robot, self._status, self._pose)
        for ent in ents:
            if ent is not None:
                with contextlib.suppress(Exception):  # closing anyway
                    ent.undeclare()
        if not self.session.is_closed():
            self.session.close()


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
) -> zenoh.Config:
    """A ``zenoh.Config``: peer/client/router mode, explicit endpoints, no multicast
    scouting unless asked (on one host, or across hosts through zenohd routers)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


#: How long ``poses()`` waits for the next pose before it raises (s).
POSES_TIMEOUT_S = 3.0
#: How long ``latest()``, ``calibration()`` and ``alive()`` wait for an answer (s).
QUERY_TIMEOUT_S = 2.0
#: How often a query that found no daemon is asked again within its timeout (s): a
#: session that opened before the daemon started reaches it only once it reconnects.
_RETRY_S = 0.05

log = logging.getLogger("tracker.client")
robot_log = logging.getLogger("drivers.zenoh_robot")


class TrackerUnavailable(ConnectionError):
    """No tracker daemon answered, or the one that did stopped. The message names the
    key, the endpoints, and what to check."""


class _Mailbox:
    """What Zenoh's callback threads hand the consumer, and whether a daemon is alive.

    Newest mode (``every=False``): one slot per key (per camera); a newer message
    replaces an unread one (counted in ``skipped``); slots are read oldest-updated first,
    so no camera starves. Every mode: one FIFO of at most ``queue`` messages; when full,
    the oldest is dropped (counted in ``dropped``). Payloads stay bytes until read: a
    skipped message is never parsed.
    """

    def __init__(self, every: bool, queue: int) -> None:
        self.every, self.queue = every, queue
        self.cond = threading.Condition()
        self.fifo: deque[bytes] = deque()
        self.slots: dict[str, bytes] = {}
        self.dropped = self.skipped = 0
        #: Payloads over MAX_MESSAGE_BYTES, refused before they are queued.
        self.oversize = 0
        self.appended = self.consumed = 0  # every mode: messages put; taken or dropped
        self.alive: set[str] = set()
        #: (token key, messages put by then) once no token is left after one was seen.
        self.gone: tuple[str, int] | None = None
        self.closed = False

    def put_sample(self, sample: zenoh.Sample) -> None:
        """A Zenoh callback: queue the sample's payload, unless it is too big to be a
        pose (then only counted: a flood of huge payloads must not fill the memory)."""
        if len(sample.payload) > MAX_MESSAGE_BYTES:
            with self.cond:
                self.oversize += 1
            return
        self.put(str(sample.key_expr), sample.payload.to_bytes())

    def put(self, key: str, payload: bytes) -> None:
        with self.cond:
            if self.every:
                if len(self.fifo) >= self.queue:
                    self.fifo.popleft()
                    self.dropped += 1
                    self.consumed += 1
                self.fifo.append(payload)
                self.appended += 1
            else:
                if self.slots.pop(key, None) is not None:
                    self.skipped += 1
                self.slots[key] = payload  # re-inserted: now the last to be read
            self.cond.notify()

    def liveliness(self, key: str, present: bool) -> None:
        with self.cond:
            if present:
                self.alive.add(key)
            else:
                self.alive.discard(key)
                if not self.alive and self.gone is None:
                    self.gone = (key, self.appended)
            self.cond.notify()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def _stop_due(self) -> bool:
        # Every mode hands out what arrived before the token went; newest mode, nothing.
        return self.gone is not None and (not self.every or self.consumed >= self.gone[1])

    def take(self, timeout: float | None) -> tuple[str, object]:
        """``("closed", None)``, ``("gone", token key)``, ``("pose", payload)`` or, after
        ``timeout`` s without any of those, ``("timeout", None)``."""
        with self.cond:
            self.cond.wait_for(
                lambda: self.closed or self._stop_due() or bool(self.fifo or self.slots),
                timeout,
            )
            if self.closed:
                return "closed", None
            if self._stop_due():
                return "gone", self.gone[0]
            if self.fifo:
                self.consumed += 1
                return "pose", self.fifo.popleft()
            if self.slots:
                return "pose", self.slots.pop(next(iter(self.slots)))
            return "timeout", None


class PoseStream:
    """What :meth:`TrackerClient.poses` returns: an iterator of :class:`Pose`, the newest
    one at each step (default) or every one through a bounded queue (``every=True``).

    Read any time: ``skipped`` (newest mode: poses replaced by a newer one before they
    were read — by design, not a loss), ``dropped`` (every mode: poses lost because the
    queue was full; a warning is logged once at the start of each burst of drops),
    ``key`` (the key expression subscribed). It raises :class:`TrackerUnavailable`, and
    ends, when no pose comes within ``timeout`` s or the daemon's liveliness token goes
    away. Subscribed from construction until :meth:`close`, the end of a ``with`` block,
    garbage collection or the client's ``close()``.
    """

    def __init__(
        self, client: TrackerClient, camera: str, timeout: float | None, every: bool, queue: int
    ) -> None:
        self._subs: list = []
        if queue < 1:
            raise ValueError(f"poses: queue must be at least 1, got {queue}")
        k = keys(client.prefix, camera)
        self.key, self._client, self._timeout = k["pose"], client, timeout
        self._box = box = _Mailbox(every, queue)
        self._seen_dropped, self._in_burst = 0, False
        self._refusals = Refusals()
        self._seen_oversize = 0
        # The callbacks hold the mailbox, never the stream: dropping the stream frees it.
        self._subs = [
            client.session.declare_subscriber(self.key, box.put_sample),
            client.session.liveliness().declare_subscriber(
                k["alive"],
                lambda s: box.liveliness(str(s.key_expr), s.kind == zenoh.SampleKind.PUT),
                history=True,
            ),
        ]

    @property
    def dropped(self) -> int:
        return self._box.dropped

    @property
    def skipped(self) -> int:
        return self._box.skipped

    @property
    def invalid(self) -> int:
        """Messages skipped because they are not valid ``tracker.pose/1``: not JSON, NaN
        or infinity, a wrong shape, a non-rigid matrix, fields that contradict the
        status, over the size limit (:func:`tracker.schema.validate`)."""
        return self._refusals.count + self._box.oversize - self._seen_oversize

    def __iter__(self) -> PoseStream:
        return self

    def __next__(self) -> Pose:
        # The timeout is for a *valid* pose: a publisher of garbage looks like silence.
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            kind, got = self._box.take(left)
            self._report_drops()
            self._count_oversize()
            if kind == "pose":
                pose, problem = pose_from_payload(got)
                if pose is not None:
                    return pose
                self._refused(problem)
                continue
            self.close()
            if kind == "closed":
                raise StopIteration
            raise TrackerUnavailable(self._client._unavailable(*self._why(kind, got)))

    def _why(self, kind: str, got: object) -> tuple[str, str]:
        """What happened and what to check, for a stream that ends (``gone``, ``timeout``)."""
        if kind == "gone":
            what = f"the tracker publishing {self.key} stopped (its liveliness token {got} went)"
            return what, "restart `tracker run`, then call poses() again (a new run_id)"
        what = f"no pose on {self.key} within {self._timeout:g} s"
        if self.invalid:
            what += f" ({self.invalid} invalid messages skipped: PoseStream.invalid)"
            return what, "another publisher on this key? see the warnings logged"
        if self._box.alive:
            return what, "the daemon is alive but publishes nothing: see its log and status key"
        return what, "is `tracker run` running for this camera and listening there"

    def _refused(self, problem: str, n: int = 1) -> None:
        """Count invalid messages; log the first of a burst, then once per 10 s."""
        n = self._refusals.refuse(problem, time.monotonic_ns(), n)
        if n is not None:
            log.warning(
                "poses() on %s: skipped %d invalid message(s), the last: %s "
                "(%d so far: PoseStream.invalid)",
                self.key, n, problem, self.invalid,
            )  # fmt: skip

    def _count_oversize(self) -> None:
        """Payloads the callback refused for their size, counted as refusals here."""
        new = self._box.oversize - self._seen_oversize
        if new > 0:
            self._seen_oversize = self._box.oversize
            self._refused(f"a payload over {MAX_MESSAGE_BYTES} bytes", new)

    def _report_drops(self) -> None:
        """Warn once per burst: a burst is consecutive reads that each find new drops."""
        dropped = self._box.dropped
        if dropped > self._seen_dropped and not self._in_burst:
            log.warning(
                "poses(every=True) on %s: the consumer is behind, the queue of %d is full "
                "and the oldest poses are dropped (%d so far: PoseStream.dropped)",
                self.key, self._box.queue, dropped,
            )  # fmt: skip
        self._in_burst = dropped > self._seen_dropped
        self._seen_dropped = dropped

    def close(self) -> None:
        """Undeclare the subscriptions (idempotent); iterating then stops."""
        subs, self._subs = self._subs, []
        for sub in subs:
            with contextlib.suppress(Exception):  # the session may be closed already
                sub.undeclare()
        if hasattr(self, "_box"):
            self._box.close()

    def __enter__(self) -> PoseStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()


class TrackerClient:
    """A Zenoh session (peer by default) connected to tracker daemons.

    ``connect``: the daemons' endpoints (their ``zenoh.listen``). Every call that waits
    takes a timeout and raises :class:`TrackerUnavailable` (a ``ConnectionError``) when no
    daemon answers in time; nothing blocks forever unless asked (``timeout=None``).
    """

    def __init__(
        self,
        connect: Sequence[str] = (DEFAULT_ENDPOINT,),
        mode: str = "peer",
        key_prefix: str = DEFAULT_PREFIX,
        multicast_scouting: bool = False,
    ) -> None:
        self.prefix, self.connect, self.mode = key_prefix, list(connect), mode
        self.session = zenoh.open(session_config(mode, (), connect, multicast_scouting))
        self._streams: weakref.WeakSet[PoseStream] = weakref.WeakSet()
        self._refusals = Refusals()

    @property
    def invalid(self) -> int:
        """Replies to :meth:`latest` and :meth:`calibration` skipped as invalid (a
        stream counts its own: ``PoseStream.invalid``)."""
        return self._refusals.count

    def _refused(self, key: str, problem: str) -> None:
        n = self._refusals.refuse(problem, time.monotonic_ns())
        if n is not None:
            log.warning(
                "reply on %s skipped: %s (%d invalid replies so far: TrackerClient.invalid)",
                key, problem, self.invalid,
            )  # fmt: skip

    def _unavailable(self, what: str, check: str) -> str:
        """A :class:`TrackerUnavailable` message: what happened, where, what to check."""
        where = ", ".join(self.connect) or "no endpoint (multicast scouting only)"
        return (
            f"{what}; connected to {where} ({self.mode} mode, key prefix {self.prefix!r}): {check}?"
        )

    def _query(self, key: str, timeout: float, liveliness: bool = False) -> list[zenoh.Reply]:
        """The replies to a query on ``key``, asked again until one comes or ``timeout``
        s pass (empty then): a daemon being reconnected to answers a moment later."""
        deadline = time.monotonic() + timeout
        get = self.session.liveliness().get if liveliness else self.session.get
        while True:
            left = deadline - time.monotonic()
            replies = list(get(key, timeout=max(left, 0.001)))
            if replies or left <= _RETRY_S:
                return replies
            time.sleep(_RETRY_S)

    def latest(self, camera: str, timeout: float = QUERY_TIMEOUT_S) -> Pose | None:
        """The newest pose of ``camera``; None if its daemon answers but has none yet, or
        answers only with invalid messages (skipped, counted in :attr:`invalid` and
        logged; never raised). :class:`TrackerUnavailable` if no daemon answers within
        ``timeout`` s."""
        key = keys(self.prefix, camera)["latest"]
        replies = self._query(key, timeout)
        for reply in replies:
            if reply.ok is not None:
                pose, problem = pose_from_payload(reply.ok.payload.to_bytes())
                if pose is not None:
                    return pose
                self._refused(key, problem)
        if replies:
            return None  # an error reply ("no pose yet"), or nothing valid
        raise TrackerUnavailable(self._unavailable(
            f"no tracker answered on {key} within {timeout:g} s",
            "is `tracker run` running for this camera and listening there",
        ))  # fmt: skip

    def calibration(self, camera: str, timeout: float = QUERY_TIMEOUT_S) -> dict:
        """The camera's intrinsics, extrinsics and marker as the daemon serves them;
        :class:`TrackerUnavailable` if no daemon answers within ``timeout`` s."""
        key = keys(self.prefix, camera)["calibration"]
        replies = self._query(key, timeout)
        for reply in replies:
            if reply.ok is not None:
                try:
                    calibration = decode(reply.ok.payload.to_bytes())
                except ValueError as e:
                    self._refused(key, f"not JSON ({e})")
                    continue
                if isinstance(calibration, dict):
                    return calibration
                self._refused(key, "not a JSON object")
        what = f"no tracker answered on {key} within {timeout:g} s"
        if replies:
            what = f"no valid calibration on {key} ({len(replies)} replies, none a JSON object)"
        raise TrackerUnavailable(self._unavailable(
            what, "is `tracker run` running for this camera and listening there"
        ))  # fmt: skip

    def alive(self, camera: str = "*", timeout: float = 1.0) -> bool:
        """Whether a daemon for ``camera`` (``"*"``: any) holds its liveliness token,
        asked for up to ``timeout`` s (so False takes the whole timeout)."""
        return bool(self._query(keys(self.prefix, camera)["alive"], timeout, liveliness=True))

    def payloads(
        self, key: str, timeout: float | None = None, backlog: int = 1000
    ) -> Iterator[tuple[str, bytes | None]]:
        """``(key, payload)`` of every sample on a key expression, in order, unparsed; a
        consumer more than ``backlog`` behind loses the oldest, never the newest; a
        payload over :data:`tracker.schema.MAX_MESSAGE_BYTES` is given as None (its key
        still says where it came from). Stops (no exception) after ``timeout`` s
        without a sample (None: never)."""
        buf: deque = deque(maxlen=backlog)
        cond = threading.Condition()

        def on_sample(sample) -> None:
            big = len(sample.payload) > MAX_MESSAGE_BYTES
            item = (str(sample.key_expr), None if big else sample.payload.to_bytes())
            with cond:
                buf.append(item)
                cond.notify()

        sub = self.session.declare_subscriber(key, on_sample)
        try:
            while True:
                with cond:
                    if not buf and not cond.wait_for(lambda: bool(buf), timeout):
                        return
                    item = buf.popleft()
                yield item
        finally:
            sub.undeclare()

    def messages(
        self, key: str, timeout: float | None = None, backlog: int = 1000
    ) -> Iterator[dict]:
        """Raw JSON messages on a key expression (e.g. ``tracker/*/status``), in order; a
        consumer more than ``backlog`` behind loses the oldest, never the newest. Only
        strict JSON is given (:func:`tracker.schema.decode`: no NaN or infinity, no
        payload over the size limit); anything else is skipped. Stops (no exception)
        after ``timeout`` s without a message (None: never)."""
        for _, payload in self.payloads(key, timeout, backlog):
            if payload is None:
                continue  # over the size limit
            try:
                msg = decode(payload)
            except ValueError:
                continue  # not JSON: not ours
            yield msg

    def poses(
        self,
        camera: str = "*",
        timeout: float | None = POSES_TIMEOUT_S,
        every: bool = False,
        queue: int = 1000,
    ) -> PoseStream:
        """Poses of ``camera`` (``"*"``: every camera) as a :class:`PoseStream`.

        By default each step yields the newest pose (per camera): a consumer slower than
        the daemon skips to the newest and never falls behind. ``every=True``: every pose
        in order through a queue of ``queue``; when it is full the oldest go, counted in
        ``.dropped`` and logged. Raises :class:`TrackerUnavailable` when no pose comes
        within ``timeout`` s (None: wait forever) or the daemon's liveliness token goes
        (it stopped): call ``poses()`` again, and compare ``run_id`` to see a restart.
        Messages that are not valid ``tracker.pose/1`` are skipped, never raised:
        counted in the stream's ``invalid`` and logged (the first, then once per 10 s).
        """
        stream = PoseStream(self, camera, timeout, every, queue)
        self._streams.add(stream)
        return stream

    def close(self) -> None:
        for stream in list(self._streams):
            stream.close()
        self.session.close()

    def __enter__(self) -> TrackerClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZenohRobotLink:
    """A robot pose prior from Zenoh: ``tracker.robot_pose/1`` messages on ``key`` (any
    robot brand, a ROS bridge, a PLC), a :class:`drivers.protocols.RobotLink`.

    It shares the daemon's session (so it reaches whatever the daemon's endpoints
    reach). The sender's clock is mapped onto this host's by the least-delayed message;
    a pose older than ``max_age_s`` is never a prior. Malformed messages — not strict
    JSON, a non-finite or out-of-range ``t_s``, a ``T_base_tcp`` that is no rigid
    transform (:func:`tracker.schema.robot_pose_from_message`) — are never used: counted
    in ``health().refused``, the last in ``last_error``, logged (the first, then once per
    10 s with the count).
    """

    def __init__(self, session: zenoh.Session, key: str, max_age_s: float = 0.1) -> None:
        self.session = session
        self.key = key
        history = PoseHistory(
            capacity=2000, max_gap_ns=50_000_000, max_extrapolation_ns=5_000_000,
            max_age_ns=int(max_age_s * 1e9),
        )  # fmt: skip
        self._poses = DevicePoses(history, clock_window=2000)
        self._health = RobotHealth()
        self._refusals = Refusals()
        self._lock = threading.Lock()
        self._sub = None

    def connect(self) -> None:
        if self._sub is None:
            self._sub = self.session.declare_subscriber(self.key, self._on_sample)
            with self._lock:
                self._health.connected = True

    def _on_sample(self, sample: zenoh.Sample) -> None:
        t_recv = time.monotonic_ns()
        try:
            if len(sample.payload) > MAX_MESSAGE_BYTES:  # not even copied
                raise ValueError(f"a payload over {MAX_MESSAGE_BYTES} bytes")
            t_s, T_base_tcp = robot_pose_from_message(decode(sample.payload.to_bytes()))
        except ValueError as e:  # decode and the message check raise nothing else
            with self._lock:
                self._health.last_error = f"{self.key}: {e}"
                self._health.refused += 1
                n = self._refusals.refuse(str(e), t_recv)
            if n is not None:  # the first of a burst, then one line per interval
                robot_log.warning("robot pose refused", extra={"fields": {
                    "key": self.key, "error": str(e), "refused_since_last": n,
                    "refused": self._refusals.count}})  # fmt: skip
            return
        with self._lock:
            self._poses.add(t_s, t_recv, T_base_tcp)
            self._health.states += 1

    def latest(self) -> RobotState | None:
        return None  # poses only: no modes come with them

    def pose_at(self, t_ns: int) -> PoseAt:
        with self._lock:
            return self._poses.at(t_ns)

    def health(self) -> RobotHealth:
        with self._lock:
            return replace(self._health, state_age_s=self._poses.age_s(time.monotonic_ns()))

    def close(self) -> None:
        if self._sub is not None:
            with contextlib.suppress(Exception):  # the session may be closing too
                self._sub.undeclare()
            self._sub = None
        with self._lock:
            self._health.connected = False
