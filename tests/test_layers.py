"""The layer contracts (import-linter, in pyproject.toml) cover the whole core.

`lint-imports` (run by scripts/test) checks the arrows; this checks that no core module
escapes them by being left off the list.
"""

import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUTSIDE_CORE = {"app", "sim", "bench", "client"}


def _contracts() -> list[dict]:
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    return doc["tool"]["importlinter"]["contracts"]


def test_every_core_module_is_under_the_core_contract():
    core = next(c for c in _contracts() if c["name"].startswith("core:"))
    listed = set(core["source_modules"])
    found = set()
    for p in (REPO / "tracker").iterdir():
        name = p.stem if p.suffix == ".py" else p.name
        if name.startswith("__") or name in OUTSIDE_CORE:
            continue
        if p.suffix == ".py" or (p / "__init__.py").is_file():
            found.add(f"tracker.{name}")
    assert found, "no core modules found"
    assert found - listed == set(), "core modules missing from the import contract"
    assert listed - found == set(), "contract lists modules that do not exist"


def test_the_core_forbids_devices_network_and_threads():
    core = next(c for c in _contracts() if c["name"].startswith("core:"))
    for m in ("drivers", "tracker.app", "tracker.sim", "zenoh", "threading", "socket"):
        assert m in core["forbidden_modules"], m
