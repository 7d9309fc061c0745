"""Zenoh transport for the tracker: session set-up, the daemon's publisher side.

Keys (``<p>`` the key prefix, default ``tracker``; ``<cam>`` the camera name):
``<p>/<cam>/pose`` (one ``tracker.pose/1`` JSON per frame, congestion control DROP),
``<p>/<cam>/status`` (periodic JSON), liveliness token ``<p>/<cam>/alive``, queryables
``<p>/<cam>/pose/latest`` and ``<p>/<cam>/calibration``.
"""

from __future__ import annotations

import contextlib
import json
import threading

import zenoh


class TrackerPublisher:
    """Everything the daemon puts on Zenoh for one camera."""

    def __init__(
        self,
        config: zenoh.Config,
        camera: str,
        calibration: dict,
        key_prefix: str = "tracker",
    ) -> None:
        self.session = zenoh.open(config)
        base = f"{key_prefix}/{camera}"
        self.keys = {
            "pose": f"{base}/pose",
            "status": f"{base}/status",
            "alive": f"{base}/alive",
            "latest": f"{base}/pose/latest",
            "calibration": f"{base}/calibration",
        }
        json_enc = zenoh.Encoding.APPLICATION_JSON
        self._pose = self.session.declare_publisher(
            self.keys["pose"],
            encoding=json_enc,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._status = self.session.declare_publisher(self.keys["status"], encoding=json_enc)
        self._token = self.session.liveliness().declare_token(self.keys["alive"])
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._calibration = json.dumps(calibration).encode()
        self._q_latest = self.session.declare_queryable(
            self.keys["latest"], self._on_latest, complete=True
        )
        self._q_calib = self.session.declare_queryable(
            self.keys["calibration"], self._on_calibration, complete=True
        )
        self.published = 0
        self.errors = 0

    def _on_latest(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._latest
        if payload is None:
            query.reply_err(b'{"error": "no pose yet"}')
        else:
            # Reply on our own key, so a wildcard query can tell the cameras apart.
            query.reply(self.keys["latest"], payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_calibration(self, query: zenoh.Query) -> None:
        query.reply(
            self.keys["calibration"], self._calibration, encoding=zenoh.Encoding.APPLICATION_JSON
        )

    def publish_pose(self, payload: bytes) -> None:
        """Publish one pose message (never blocks: DROP under congestion)."""
        with self._lock:
            self._latest = payload
        try:
            self._pose.put(payload)
            self.published += 1
        except zenoh.ZError:
            self.errors += 1

    def publish_status(self, status: dict) -> None:
        try:
            self._status.put(json.dumps(status).encode())
        except zenoh.ZError:
            self.errors += 1

    def has_subscribers(self) -> bool:
        return bool(self._pose.matching_status.matching)

    def close(self) -> None:
        for ent in (self._q_latest, self._q_calib, self._token, self._status, self._pose):
            with contextlib.suppress(Exception):  # closing anyway
                ent.undeclare()
        self.session.close()
