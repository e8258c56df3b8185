"""The shape of the code, checked on the source itself: the dependency direction of the four
packages (gcs -> planners, links, maps; planners -> maps; links -> planners.energy only), no
import circle between modules, modules and classes of a size one person can hold, and no
pointer to documents outside the repository. Ruff and mypy run in ``.ci/run``."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "planners", "links", "maps")


def _imports(package: str) -> dict[str, set[str]]:
    """Each module of ``package`` -> the project modules it imports."""
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        if "data" in path.relative_to(ROOT / package).parts:
            continue  # generator scripts for bundled data, never imported at run time
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
        out[str(path.relative_to(ROOT))] = {m for m in found if m.split(".")[0] in PACKAGES}
    return out


def test_maps_knows_nothing_of_the_others() -> None:
    bad = {f: m for f, m in _imports("maps").items() if any(not x.startswith("maps") for x in m)}
    assert bad == {}


def test_planners_depend_only_on_maps() -> None:
    allowed = ("planners", "maps")
    bad = {
        f: m for f, m in _imports("planners").items()
        if any(x.split(".")[0] not in allowed for x in m)
    }
    assert bad == {}


def test_energy_is_a_leaf() -> None:
    assert _imports("planners")["planners/energy.py"] == set()


def test_links_use_only_the_energy_model() -> None:
    bad = {
        f: m for f, m in _imports("links").items()
        if any(not (x.startswith("links") or x == "planners.energy") for x in m)
    }
    assert bad == {}


MAX_MODULE_LINES = 600
MAX_CLASS_LINES = 400


def _sources() -> list[Path]:
    return [
        p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))
        if "data" not in p.relative_to(ROOT / pkg).parts
    ]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _module_graph() -> nx.DiGraph:
    """Module -> every project module it imports, at any depth of the file (lazy and
    type-checking imports too: a circle through either still ties the two modules together).
    ``from pkg import name`` counts as importing ``pkg.name`` when that is a module."""
    modules = {_module_name(p): p for p in _sources()}
    g = nx.DiGraph()
    g.add_nodes_from(modules)
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                sub = [f"{node.module}.{a.name}" for a in node.names]
                targets = [t for t in sub if t in modules] or [node.module]
            for t in targets:
                if t in modules and t != name and not name.startswith(t + "."):
                    g.add_edge(name, t)
    return g


def test_no_import_circle() -> None:
    """A package's ``__init__`` re-exports its modules, so edges into a package face are left
    out: a circle must run between modules themselves."""
    g = _module_graph()
    faces = {n for n in g if (ROOT / n.replace(".", "/") / "__init__.py").exists()}
    g.remove_nodes_from(faces)
    assert [sorted(c) for c in nx.simple_cycles(g)] == []


def test_modules_and_classes_stay_small() -> None:
    big: list[str] = []
    for path in _sources():
        text = path.read_text(encoding="utf-8")
        rel = path.relative_to(ROOT)
        if (n := len(text.splitlines())) > MAX_MODULE_LINES:
            big.append(f"{rel}: {n} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                length = node.end_lineno - node.lineno + 1
                if length > MAX_CLASS_LINES:
                    big.append(f"{rel}: class {node.name} {length} lines")
    assert big == []


def test_no_pointer_outside_the_repository() -> None:
    """The project describes its formats in ``docs/``; nothing it ships or tests points to a
    document a fresh clone does not have (the SITL tests find ArduPilot's SITL beside the
    clone, and skip without it: that is the one outside path)."""
    needles = ("design.md", "seed-paper", "shared/docs", "shared/hooks")
    files = [*_sources(), *sorted((ROOT / "tests").rglob("*.py")),
             *sorted((ROOT / "bench").glob("*.py")), *sorted((ROOT / "docs").glob("*.md")),
             ROOT / "README.md"]
    hits = [
        f"{f.relative_to(ROOT)}:{i}" for f in files
        for i, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1)
        if any(n in line for n in needles) and f.name != "test_architecture.py"
    ]
    assert hits == []
