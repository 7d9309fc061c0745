"""The client side: receive the tracker's poses in your own robot program.

::

    from tracker.client import TrackerClient, TrackerUnavailable
    with TrackerClient(connect=["tcp/127.0.0.1:7447"]) as c:
        print(c.alive("demo"))              # is its daemon running (liveliness token)
        print(c.latest("demo"))             # one query: the newest pose
        try:
            for pose in c.poses("demo"):    # the newest Pose at each step, never stale
                if pose.ok:
                    print(pose.frame, pose.position, pose.quaternion_xyzw)
        except TrackerUnavailable as e:     # no daemon, silent for 3 s, or it stopped
            print(e)

``poses(camera, every=True, queue=N)`` gives every pose instead, losing the oldest when
``N`` are unread (counted in the stream's ``dropped``). ``Pose.run_id`` changes when the
daemon restarts (its ``seq`` starts again). Needs eclipse-zenoh. Poses are
``tracker.pose/1`` messages (see :mod:`tracker.schema`, ``docs/pose-schema.md``) parsed
into :class:`Pose`; a message that does not validate (NaN, a wrong shape, a non-rigid
matrix, …) is skipped and counted in the stream's ``invalid``, never raised. A thin
facade: the transport lives in :mod:`drivers.zenoh_io`.

The serial link's frames (``[serial]``, ``docs/serial-protocol.md``) decode with
:class:`StreamDecoder` (bytes as they arrive from the port, in any pieces; garbage and
corrupted frames skipped and counted in ``counts``) or :func:`decode_frame` (one frame)
into :class:`SerialPose` (the same names in :mod:`tracker.serial_frame`, which needs no
Zenoh)::

    import serial
    from tracker.client import StreamDecoder
    port, dec = serial.Serial("/dev/ttyUSB0", 115200, timeout=0.1), StreamDecoder()
    while True:
        for pose in dec.feed(port.read(4096)):
            print(pose.seq, pose.status, pose.position)
"""

from drivers.zenoh_io import (
    POSES_TIMEOUT_S,
    PoseStream,
    TrackerClient,
    TrackerUnavailable,
    session_config,
)
from tracker.schema import Pose, Status
from tracker.serial_frame import SerialPose, StreamDecoder, decode_frame

__all__ = [
    "POSES_TIMEOUT_S",
    "Pose",
    "PoseStream",
    "SerialPose",
    "Status",
    "StreamDecoder",
    "TrackerClient",
    "TrackerUnavailable",
    "decode_frame",
    "session_config",
]
