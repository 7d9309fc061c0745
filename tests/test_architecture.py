import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "tracker"


def test_core_never_imports_drivers():
    # tracker/app is the wiring layer (CLI, service); the rest is the core.
    for f in CORE.rglob("*.py"):
        if "app" in f.relative_to(CORE).parts:
            continue
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert n.split(".")[0] != "drivers", f"{f.name} imports {n}"
