"""Thin adapters to the outside world behind small protocols: cameras (OpenCV/V4L2,
DepthAI, replay), the robot (ur-rtde, the controller simulator), serial, the recorder.
The core (`tracker`) never imports this package."""
