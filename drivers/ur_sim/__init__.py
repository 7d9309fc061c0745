"""A simulated Universal Robots controller that the real, unmodified ur-rtde library
drives: RTDE (30004), the dashboard (29999) and the script port (30003), around the pure
TCP model :class:`tracker.sim.ur_model.URModel`.

- :mod:`.rtde_wire`: RTDE framing and field types (pure).
- :mod:`.controller`: registers, the control script's command protocol, the watchdog,
  the output values (pure).
- :mod:`.server`: sockets and the fixed-rate loop; :func:`.server.run` serves until a
  signal. ``tracker sim-robot`` is the command.
"""
