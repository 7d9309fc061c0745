"""Real-time pose of a triangle mark on a robot tool: the core (no devices, no network).

Modules: ``transforms`` (4×4 rigid transforms), ``camera`` (pinhole + plumb-bob model),
``camera_info`` (ROS camera_info YAML), ``p3p`` (every P3P solution), ``p4p`` (pose of four
coplanar points), ``singularity`` (conditioning of a 3-point pose).
"""

__version__ = "0.1.0"
