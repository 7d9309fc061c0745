"""`tracker bench pose`: the table's shape on a tiny run (not its numbers)."""

from tracker.bench import pose


def test_bench_pose_prints_a_row_per_recording_and_prior_and_the_pooled_rows(run_cli):
    p = run_cli("bench", "pose", "--frames", 4, "--seed", 1, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[0].startswith("pose: 4 rendered recordings × 4 frames (seed 1)")
    assert lines[1].split() == " ".join(c for c, _ in pose.COLUMNS).split()
    rows = lines[3:]
    names = [*pose.RECORDINGS, "all"]
    assert len(rows) == len(names) * len(pose.PRIORS)
    for i, row in enumerate(rows):
        name, prior = names[i % len(names)], pose.PRIORS[i // len(names)]
        assert row.startswith(f"{name:18s} {prior:6s}"), row
        cells = row[25:].split()
        assert len(cells) == len(pose.COLUMNS) - 2, row
        frames = int(cells[0])
        assert frames == (16 if name == "all" else 4)
        for c in cells[1:]:
            assert c == "n/a" or float(c) >= 0, row
    # Progress on stderr only: one line per stage and the end, none on stdout.
    ours = [x for x in p.stderr.splitlines() if x.startswith("bench pose: ")]
    assert len(ours) == pose.STAGES + 1, p.stderr
    assert "bench pose:" not in p.stdout and "render:" not in p.stdout
