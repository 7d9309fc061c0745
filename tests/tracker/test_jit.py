"""tracker.jit: the switch and where the kernels are cached."""

import re
from pathlib import Path

from tracker import jit


def test_the_cache_is_named_for_the_sources_and_not_nested_in_a_child(monkeypatch, tmp_path):
    d = jit.kernel_cache_dir(tmp_path)
    assert d.parent == tmp_path and re.fullmatch(r"kernels-[0-9a-f]{12}", d.name)
    assert d.name == f"kernels-{jit.source_digest()}"
    # A child process inherits NUMBA_CACHE_DIR already pointing at the folder.
    monkeypatch.delitem(jit._state, "cache_base", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(d))
    assert jit.kernel_cache_dir() == d
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "base"))
    assert jit.kernel_cache_dir() == tmp_path / "base" / d.name


def test_the_digest_changes_with_any_source(monkeypatch, tmp_path):
    src = tmp_path / "tracker"
    (src / "detect").mkdir(parents=True)
    (src / "jit.py").write_text("x = 1\n")
    (src / "detect" / "lines.py").write_text("y = 2\n")
    monkeypatch.setattr(jit, "__file__", str(src / "jit.py"))
    digests = []
    for text in ("y = 2\n", "y = 3\n"):
        (src / "detect" / "lines.py").write_text(text)
        monkeypatch.delitem(jit._state, "digest", raising=False)
        digests.append(jit.source_digest())
    monkeypatch.delitem(jit._state, "digest", raising=False)
    assert digests[0] != digests[1]


def test_the_numpy_path_switch_holds_only_within():
    before = jit.enabled()
    with jit.numpy_path():
        assert not jit.enabled()
    assert jit.enabled() == before
    assert Path(jit.__file__).name == "jit.py"
