"""Real-time pose of a triangle mark on a robot tool.

The core (arrays in, arrays out; no devices, no network, no threads):
``transforms`` (4×4 rigid transforms ``T_a_b``), ``camera`` (pinhole + plumb-bob),
``camera_info`` (ROS camera_info YAML), ``p3p`` (every P3P solution), ``p4p`` (four
coplanar points), ``singularity`` (danger cylinder, interaction matrix, quality record),
``detect`` (the triangle detector), ``pipeline`` (frame → chosen pose or "ambiguous"),
``schema`` (the ``tracker.pose/1`` message), ``render`` and ``trajectory`` (synthetic
frames with ground truth).

Outside the core: ``client`` (receive poses over Zenoh in your own program) and ``app``
(the ``tracker`` command, the daemon's wiring, benchmarks) — the only places that touch
the network or, for ``app``, the ``drivers`` package.
"""

__version__ = "0.1.0"
