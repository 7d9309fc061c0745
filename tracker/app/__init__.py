"""The application layer: the `tracker` command, the config, the daemon's wiring.

The one place that joins the core (``tracker``), the simulation (``tracker.sim``) and the
drivers (``drivers``); it imports drivers lazily, inside the commands that need them.
``cli`` (the command), ``config`` (the TOML file, validated), ``service`` (config →
drivers → pipeline → sinks), ``slot`` (the newest-wins frame mailbox), ``logs`` (JSON
lines), ``record``, ``evaluate`` (`tracker replay`), ``rendering`` (`tracker render`).
"""
