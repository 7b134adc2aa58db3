"""The house by stage: the README's layout is the code's, and the packages import in one
direction (no cycles at import time; the engine never imports the UI)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "ppa_viewer")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports(path: Path, top_level_only: bool, known: set[str] | frozenset = frozenset()) -> set[str]:
    """Modules that ``path`` imports (at import time only, with ``top_level_only``).

    ``from pkg import sub`` counts as importing ``pkg.sub`` when that is one of the ``known``
    modules, else as importing ``pkg`` (where the name is defined).
    """
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.add(sub if sub in known else node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return found


def import_graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: {m for m in imports(path, True, set(mods)) if m in mods and m != name}
            for name, path in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    assert cycles(import_graph()) == []


def test_engine_imports_no_ui():
    for name, path in modules().items():
        if name.startswith("core"):
            bad = {m for m in imports(path, False) if m.split(".")[0] in ("viser", "ppa_viewer")}
            assert not bad, f"{path} imports {sorted(bad)}"


def test_nothing_reads_the_developers_shared_folder():
    for folder in ("core", "ppa_viewer", "tests", "benchmarks"):
        for path in (ROOT / folder).rglob("*.py"):
            if path.name == "test_layout.py":
                continue
            text = path.read_text()
            assert "../shared" not in text and "shared/METHOD" not in text, path


def readme_tree() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    block = section.split("```", 2)[1]
    return [ln for ln in block.splitlines()[1:] if ln.strip()]


def tree_paths(lines: list[str]) -> set[str]:
    """``core/agents/`` etc. from an indented tree (2 spaces a level, ``# comments``)."""
    paths: set[str] = set()
    parents: list[str] = []
    for ln in lines:
        entry = ln.split("#", 1)[0].rstrip()
        if not entry.strip():
            continue
        depth = (len(entry) - len(entry.lstrip())) // 2
        name = entry.strip()
        parents = parents[:depth] + [name]
        paths.add("".join(parents))
    return paths


def test_readme_layout_matches_the_code():
    listed = tree_paths(readme_tree())
    for p in listed:
        assert (ROOT / p).exists(), f"README's layout lists {p}, which does not exist"
    for pkg in sorted((ROOT / "core").iterdir()):
        if (pkg / "__init__.py").exists():
            assert f"core/{pkg.name}/" in listed, f"core/{pkg.name}/ is missing from the README"
    for mod in sorted((ROOT / "core").glob("*.py")):
        if mod.name != "__init__.py":
            assert f"core/{mod.name}" in listed, f"core/{mod.name} is missing from the README"


@pytest.mark.parametrize("pkg", sorted(p.name for p in (ROOT / "core").iterdir()
                                       if (p / "__init__.py").exists()))
def test_every_stage_says_what_it_takes_and_gives(pkg):
    doc = ast.get_docstring(ast.parse((ROOT / "core" / pkg / "__init__.py").read_text()))
    assert doc and len(doc.split()) >= 12, f"core/{pkg}/__init__.py needs a docstring"


def test_tyro_only_at_the_edge():
    """Engine modules read like a library: tyro is imported by config modules and entry points."""
    allowed = re.compile(r"(config|pipeline|info)\.py$")
    for path in (ROOT / "core").rglob("*.py"):
        if "tyro" in {m.split(".")[0] for m in imports(path, False)}:
            assert allowed.search(path.name), f"{path} imports tyro"


def test_ci_runs_the_readmes_test_command_verbatim():
    """.ci/run installs from nothing and runs exactly what the README tells a user to run."""
    text = (ROOT / "README.md").read_text()
    section = text.split("Set up and run the tests:", 1)[1]
    readme_cmd = section.split("```bash", 1)[1].split("```", 1)[0].strip()
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert readme_cmd in ci, f".ci/run does not run the README's test command {readme_cmd!r}"
    assert '".[test]"' in readme_cmd  # the README's two commands stay as they were
    extras = (ROOT / "pyproject.toml").read_text().split("[project.optional-dependencies]")[1]
    test_extra = next(ln for ln in extras.splitlines() if ln.startswith("test = "))
    assert '"ray>=' in test_extra  # so CI runs the Ray backend's tests too
