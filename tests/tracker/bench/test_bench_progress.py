"""`tracker bench`: the table on stdout, its stages' progress on stderr (small runs)."""

import pytest

from tracker.bench import detect, p3p, record, robust

# what → (small options, stages)
RUNS = {
    "p3p": (["--n", 2000, "--repeats", 1], 2 * p3p.STAGES_PER_SET),
    "detect": (["--n", 3], detect.STAGES),
    "robust": (["--n", 3], robust.STAGES),
    "pipeline": (["--fps", 50, "--seconds", 0.5], 4),
    "record": (["--seconds", 0.3], record.STAGES),
}


@pytest.mark.parametrize("what", list(RUNS))
def test_bench_progress_is_on_stderr_and_the_table_alone_on_stdout(what, run_cli):
    options, stages = RUNS[what]
    p = run_cli("bench", what, *options, timeout=110)
    assert p.returncode == 0, p.stderr
    assert p.stdout.lower().startswith(what)  # the table's title
    assert f"bench {what}:" not in p.stdout and "stages" not in p.stdout
    ours = [line for line in p.stderr.splitlines() if line.startswith(f"bench {what}: ")]
    # One line as each stage starts, naming it, and the end.
    assert len(ours) == stages + 1, p.stderr
    for i, line in enumerate(ours[:-1]):
        assert line.startswith(f"bench {what}: {i}/{stages} stages (") and " — " in line, line
    assert ours[-1].startswith(f"bench {what}: {stages}/{stages} stages (100 %), ")
