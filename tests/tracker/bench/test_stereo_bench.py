"""`tracker bench stereo`'s table on a few frames: its rows, and what they must say."""

from tracker.bench import stereo as bench_stereo


def test_the_stereo_table_has_every_row_and_stereo_decides_what_one_camera_cannot():
    out = bench_stereo._run(3, 0, "smooth")
    table = bench_stereo.format_table({"smooth": out}, 3, 0)
    lines = table.splitlines()
    assert lines[1] == "path: smooth" and lines[-1].startswith("fusion (triangulate")
    rows = {tuple(line.split()[:-10]): line.split()[-10:] for line in lines[4:-1]}
    assert set(rows) == {
        (*name.split(), mode)
        for name in ("camera 0 alone", "camera 1 alone", "stereo")
        for mode in ("choose", "none")
    }
    # no prior: one camera poses nothing, two pose every frame, ok
    assert rows[("camera", "0", "alone", "none")][1:3] == ["0.0", "0.0"]
    assert rows[("stereo", "none")][1:3] == ["100.0", "100.0"]
    # and closer than one camera (median position error, mm)
    assert float(rows[("stereo", "choose")][3]) < float(rows[("camera", "0", "alone", "choose")][3])


def test_the_node_line_measures_fused_poses_from_two_in_process_daemons():
    line = bench_stereo.node_latency(seconds=3.0, fps=20.0)
    assert line.startswith("fusion node, both daemons in its process"), line
    published = int(line.split("): ")[1].split()[0])
    two = int(line.split("(")[2].split()[0])
    assert published >= 20 and two >= 0.8 * published, line
    assert "p50" in line and "n/a" not in line
