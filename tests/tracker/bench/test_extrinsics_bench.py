"""tracker.bench.extrinsics on a few views: its tables say what they claim."""

from tracker.bench import extrinsics as bench


def _rows(table: str, first: str) -> list[list[str]]:
    return [ln.split() for ln in table.splitlines() if ln.startswith(first)]


def test_detectors_table_finds_every_rectangle_to_a_tenth_of_a_pixel():
    table = bench.detectors(poses=2)
    rows = [ln for ln in table.splitlines()[3:] if ln.strip()]
    assert len(rows) == len(bench.DETECTOR_CONDITIONS) * 2
    for ln in rows:
        cells = ln.split()
        found = next(c for c in cells if c.endswith("%"))
        assert found == "100%", ln
        median_final = float(cells[-3])  # …, median, p95, ms/image
        assert median_final < 0.1, ln  # after the sub-pixel pass


def test_pose_table_at_1_m():
    table = bench.pose_table(poses=1, views=3, distances=(1.0,), conditions=(bench.MUST_SHOW,))
    (row,) = _rows(table, "   1.00m")
    assert "100%" in row
    combined_mm = float(row[row.index("100%") + 3].split("/")[0])
    assert combined_mm < 3.0
