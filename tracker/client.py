"""The client side: receive the tracker's poses in your own robot program.

::

    from tracker.client import TrackerClient
    with TrackerClient(connect=["tcp/127.0.0.1:7447"]) as c:
        print(c.latest("demo"))            # one query: the newest pose
        for pose in c.poses("demo"):        # a stream of Pose, as they come
            if pose.ok:
                print(pose.frame, pose.position, pose.quaternion_xyzw)

Needs eclipse-zenoh. Poses are ``tracker.pose/1`` messages (see :mod:`tracker.schema`)
parsed into :class:`Pose`. A thin facade: the transport lives in :mod:`drivers.zenoh_io`.
"""

from drivers.zenoh_io import TrackerClient, session_config
from tracker.schema import Pose, Status

__all__ = ["Pose", "Status", "TrackerClient", "session_config"]
