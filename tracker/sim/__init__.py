"""Simulation: synthetic frames with exact ground truth (``render``), tool motions
(``trajectory``), what a robot reports for a true pose (``robot_model``), the render
presets (``scenes``) and the P3P problem sets (``problems``).

Used by `tracker render`, the benchmarks and the tests; the runtime never imports it.
"""
