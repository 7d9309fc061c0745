"""Thin adapters to the outside world behind the small protocols in ``protocols``.

Cameras: ``opencv_camera`` (V4L2, files and streams through OpenCV), ``replay_camera``
(a recording as a camera). ``faults`` wraps any camera with drops, stalls, disconnects.
Sinks: ``zenoh_io`` (the daemon's publisher and the client that receives its poses).
``recording`` is the ``tracker-recording/1`` format. The core (``tracker``) never imports
this package; the application layer (``tracker.app``) builds drivers from its tables.
"""
