"""`tracker bench soak`, briefly: the real daemon in its own process, watched from outside."""

import re


def test_a_short_soak_reports_memory_poses_and_a_clean_stop(run_cli):
    p = run_cli("bench", "soak", "--seconds", 4, "--interval", 1, "--fps", 100, timeout=110)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert out.startswith("soak:")
    rss = [float(m) for m in re.findall(r"^\s+\d+\s+(\d+\.\d)", out, re.M)]
    assert len(rss) >= 4 and all(50 < r < 2000 for r in rss)  # MB, sampled every second
    received = int(re.search(r"poses received (\d+)", out).group(1))
    assert received > 100  # 4 s at 100 fps, less the start
    assert "log lines at warning or above: 0" in out
    assert re.search(r"SIGTERM → exit 0 in 0\.\d\d s", out)
    assert "client errors 0" in out
