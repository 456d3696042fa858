"""The package import graph runs one way: the shared helpers (sdv_base) below everything,
sim at the bottom, data above it, language and perception beside each other, control above
them, bench on top (DESIGN.md). Every import statement counts, including the lazy ones
inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RANK = {"sdv_base": -1, "sdv_sim": 0, "sdv_data": 1, "sdv_language": 2, "sdv_perception": 2, "sdv_control": 3, "sdv_bench": 4}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(RANK)


def edges() -> list[tuple[str, str, str]]:
    out = []
    for pkg in RANK:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            for dep in imported_packages(f):
                if dep != pkg:
                    out.append((pkg, dep, str(f.relative_to(ROOT))))
    return out


def test_every_package_is_ranked():
    found = {p.parent.name for p in ROOT.glob("sdv_*/__init__.py")}
    assert found == set(RANK), f"packages without a layer: {found ^ set(RANK)}"


def test_imports_only_run_down():
    bad = [f"{f}: {a} (layer {RANK[a]}) imports {b} (layer {RANK[b]})" for a, b, f in edges() if RANK[b] >= RANK[a]]
    assert not bad, "imports that run up or sideways:\n" + "\n".join(bad)


def test_the_walker_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from sdv_bench.demo import main\n    import sdv_control.expert\n")
    assert imported_packages(f) == {"sdv_bench", "sdv_control"}
