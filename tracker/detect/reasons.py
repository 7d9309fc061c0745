"""Why a frame gave no detection: one word per cause, published as ``quality.reason``.

The names are part of the pose message (``docs/pose-schema.md``): change them only with
the schema.
"""

from __future__ import annotations

from enum import StrEnum


class Reason(StrEnum):
    """The first test a frame failed, in the order the detector applies them."""

    #: Not a usable frame: wrong type, size or channels for this camera and mode.
    BAD_IMAGE = "bad_image"
    #: No region of the mark's colour (and size) in the frame.
    NO_BLOB = "no_blob"
    #: Regions of the mark's colour, none of them a triangle.
    SHAPE = "shape"
    #: Two triangles about as good as each other: the detector does not guess.
    TWO_MARKS = "two_marks"
    #: The mark at or beyond the image border.
    OUTSIDE = "outside"
    #: A side shorter than min_side_px, or too short to scan clear of its vertices.
    TOO_SMALL = "too_small"
    #: The mark's colour or contrast missing beside an edge, or too few edge points.
    EDGE_MISSING = "edge_missing"
    #: An edge's points too far from a straight line (max_residual_px, max_vertex_sigma_px).
    EDGE_FIT = "edge_fit"
    #: An edge's ramp wider than max_edge_width_px: defocus or motion blur.
    BLURRED = "blurred"
    #: Part of an edge or a corner missing, or something other than the plate beside an
    #: edge: an occluder.
    OCCLUDED = "occluded"
    #: One edge much weaker than the others (min_contrast_ratio).
    CONTRAST = "contrast"
    #: The triangle seen mirrored: the back of the mark.
    BACK_FACE = "back_face"
