"""Real-time pose of a triangle mark on a robot tool.

The core — pure algorithms, arrays in and arrays out; no devices, network or threads:
``transforms`` (4×4 rigid transforms ``T_a_b``), ``camera`` (pinhole + plumb-bob),
``camera_info`` (ROS camera_info YAML), ``p3p`` (every P3P solution), ``p4p`` (four
coplanar points), ``singularity`` (danger cylinder, interaction matrix, quality record),
``detect`` (the triangle detector, by stage), ``pipeline`` (frame → chosen pose or
``ambiguous``), ``schema`` (the ``tracker.pose/1`` message, its keys, ``Status``,
``Pose``), ``marks`` (the seed's marks), ``errors``.

Beside it: ``sim`` (rendered frames with ground truth, trajectories, what a robot
reports), ``bench`` (the benchmarks behind ``tracker bench``), ``app`` (the ``tracker``
command, the config, the daemon's wiring) and ``client`` (a facade over the Zenoh client
in ``drivers``). The layers are import contracts in ``pyproject.toml``, checked in CI.
"""

__version__ = "0.1.0"
