"""Calibration maths (core: arrays in, arrays out): the camera's intrinsics from
checkerboards, its pose from the base rectangle, the mark on the flange, two cameras.
The commands that read images and write files are ``tracker calibrate ...``
(:mod:`tracker.app.calibrate`)."""
