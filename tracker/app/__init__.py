"""The application layer: the `tracker` command, the daemon's wiring, the benchmarks.

Everything else in `tracker` is the core (arrays in, arrays out, no devices, no network)
and never imports `drivers`; this subpackage is the one place that joins the two, and it
imports drivers lazily, inside the commands that need them.
"""
