"""Progress on stderr: plain lines off a terminal (on a fake clock: which lines, when),
a tqdm bar on one, and the real `tracker render` / `tracker replay` through a pipe."""

import io

import pytest

from tracker.app import progress as progress_mod
from tracker.app.progress import Progress, each


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(progress_mod.time, "monotonic", c)
    return c


def test_a_line_at_each_tenth_but_not_more_than_one_a_second(clock):
    out = io.StringIO()
    with Progress("render", 100, "frames", stream=out) as p:
        for k in range(1, 101):
            clock.t = 100 + k / 20  # 5 s in all: a tenth every 0.5 s
            p.update()
    assert out.getvalue().splitlines() == [
        "render: 20/100 frames (20 %), 1.0 s",
        "render: 40/100 frames (40 %), 2.0 s",
        "render: 60/100 frames (60 %), 3.0 s",
        "render: 80/100 frames (80 %), 4.0 s",
        "render: 100/100 frames (100 %), 5.0 s",
    ]


def test_a_quick_step_says_only_its_end(clock):
    out = io.StringIO()
    with Progress("replay", 30, "frames", stream=out) as p:
        for k in range(1, 31):
            clock.t = 100 + k / 100
            p.update()
    assert out.getvalue().splitlines() == ["replay: 30/30 frames (100 %), 0.3 s"]


def test_without_a_total_a_line_every_few_seconds_and_one_at_the_end(clock):
    out = io.StringIO()
    with Progress("record", None, "frames", stream=out) as p:
        for _ in range(12):
            clock.t += 1.0
            p.update(10)
    assert out.getvalue().splitlines() == [
        "record: 50 frames, 5.0 s",
        "record: 100 frames, 10.0 s",
        "record: 120 frames, 12.0 s",
    ]


def test_seconds_are_their_own_elapsed_time(clock):
    out = io.StringIO()
    with Progress("record", 2.5, "s", stream=out) as p:
        for t in (0.6, 1.3, 1.3, 2.5):
            clock.t += 0.7
            p.set(t)
    assert out.getvalue().splitlines() == [
        "record: 1.3/2.5 s (52 %)",
        "record: 2.5/2.5 s (100 %)",
    ]


def test_each_stage_is_a_line_and_the_last_one_ends_at_100(clock):
    out = io.StringIO()
    with Progress("bench p3p", 3, "stages", stream=out) as p:
        for name in ("making problems", "cv2", "ours"):
            p.stage(name)
            clock.t += 2.0
    assert out.getvalue().splitlines() == [
        "bench p3p: 0/3 stages (0 %), 0.0 s — making problems",
        "bench p3p: 1/3 stages (33 %), 2.0 s — cv2",
        "bench p3p: 2/3 stages (67 %), 4.0 s — ours",
        "bench p3p: 3/3 stages (100 %), 6.0 s",
    ]


def test_a_step_that_fails_does_not_claim_its_end(clock):
    out = io.StringIO()
    with pytest.raises(KeyError), Progress("render", 10, "frames", stream=out) as p:
        clock.t += 0.1
        p.update(9)
        raise KeyError("disk full")
    assert out.getvalue() == ""


def test_each_counts_an_item_once_the_next_is_asked_for(clock, capsys):
    seen = []
    for x in each(["a", "b", "c"], "replay", 3, "frames"):
        clock.t += 0.5
        seen.append(x)
    err = capsys.readouterr().err.splitlines()
    assert seen == ["a", "b", "c"]
    assert err == ["replay: 2/3 frames (67 %), 1.0 s", "replay: 3/3 frames (100 %), 1.5 s"]


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_it_is_a_tqdm_bar_and_no_plain_line(monkeypatch):
    monkeypatch.setattr(progress_mod, "MIN_GAP_S", 0.0)  # tqdm's delay: show it at once
    monkeypatch.setenv("COLUMNS", "100")
    out = Terminal()
    with Progress("render", 30, "frames", stream=out) as p:
        for _ in range(30):
            p.update()
    text = out.getvalue()
    # Redrawn in place (tqdm redraws at most every 0.1 s, so maybe only its first state).
    assert text.startswith("\rrender: ") and "/30 [" in text and "frames/s]" in text
    assert "\n" not in text and "(100 %)" not in text


def test_tracker_render_off_a_terminal_prints_progress_on_stderr_only(tmp_path, run_cli):
    out = tmp_path / "rec"
    p = run_cli("render", "--preset", "test", "--frames", 24, "--width", 320, "--height", 240,
                "--out", out)  # fmt: skip
    assert p.returncode == 0, p.stderr
    # stdout: the one summary line scripts read, nothing else.
    assert p.stdout.splitlines() == [p.stdout.strip()] and p.stdout.startswith("rendered 24 ")
    err = p.stderr.splitlines()
    assert err and all(line.startswith("render: ") for line in err), p.stderr
    assert err[-1].startswith("render: 24/24 frames (100 %), ")
    assert "\r" not in p.stderr  # plain lines, not a bar
    p = run_cli("replay", out, "--prior", "none")
    assert p.returncode == 0, p.stderr
    assert p.stderr.splitlines()[-1].startswith("replay: 24/24 frames (100 %), ")
    assert "replay:" not in p.stdout and p.stdout.startswith(f"{out}: 24 frames")
