"""The package layout (docs/architecture.md section 7): imports go only downward.

Every module's imports are read from its source (``ast``), function-local ones
included, so an import hidden in a function to dodge a cycle counts like any other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("agents", "world", "protocol", "tools")

# Bottom to top. A module belongs to the layer of its longest matching prefix; it may
# import its own layer and any layer of a lower rank. Layers of the same rank are peers
# and never import each other.
LAYERS: list[tuple[str, int, tuple[str, ...]]] = [
    ("errors", 0, ("setfleet.protocol.errors",)),
    ("scenario", 1, ("setfleet.protocol.scenario",)),
    ("protocol", 2, ("setfleet.protocol",)),
    ("sensor", 3, ("setfleet.world.sensor",)),
    ("agents", 4, ("setfleet.agents",)),
    ("world", 4, ("setfleet.world",)),
    ("runlog", 5, ("setfleet.tools.runlog",)),
    ("viewer", 6, ("setfleet.tools.viewer",)),
    ("runtime", 7, ("setfleet.tools.runtime",)),
    ("bench", 8, ("setfleet.tools.bench",)),
    ("api", 9, ("setfleet.tools.api",)),
    ("cli", 10, ("setfleet.tools.cli", "setfleet.tools")),
]
TRUTH = ("setfleet.world.targets", "setfleet.world.node", "setfleet.world.__main__")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["setfleet", *parts])


def modules() -> dict[str, Path]:
    found = {}
    for folder in FOLDERS:
        for py in sorted((ROOT / folder).rglob("*.py")):
            found[module_name(py)] = py
    return found


MODULES = modules()


def imports_of(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, imported module) for every import in the file, resolved to a module of ours
    when it names one (``from setfleet.x import y`` is ``setfleet.x.y`` when that is a
    module, else ``setfleet.x``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((node.lineno, sub if sub in MODULES else mod))
    return out


def layer(mod: str) -> tuple[str, int]:
    best = None
    for lname, rank, prefixes in LAYERS:
        for p in prefixes:
            if (mod == p or mod.startswith(p + ".")) and (best is None or len(p) > best[0]):
                best = (len(p), lname, rank)
    assert best is not None, f"{mod} is in no layer: add it to LAYERS"
    return best[1], best[2]


def graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, path in MODULES.items():
        for _line, imp in imports_of(path, m):
            if imp in MODULES and imp != m:
                g[m].add(imp)
    return g


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(g, WHITE)
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        colour[n] = GREY
        stack.append(n)
        for m in sorted(g[n]):
            if colour[m] == GREY:
                return stack[stack.index(m):] + [m]
            if colour[m] == WHITE and (c := visit(m)):
                return c
        stack.pop()
        colour[n] = BLACK
        return None

    for n in sorted(g):
        if colour[n] == WHITE and (c := visit(n)):
            return c
    return None


def test_every_import_of_setfleet_is_in_the_namespace():
    """No ``import agents`` or ``from tools.x import``: those would only work from the
    repo's folder, and would load a second copy of the module."""
    bad = []
    files = list(MODULES.items()) + [(p.stem, p) for p in sorted((ROOT / "tests").rglob("*.py"))]
    for m, path in files:
        for line, imp in imports_of(path, m):
            if imp.split(".")[0] in FOLDERS:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {imp}")
    assert not bad, "\n".join(bad)


def test_every_module_is_in_a_layer():
    for m in MODULES:
        layer(m)


def test_imports_go_only_downward():
    bad = []
    for m, path in MODULES.items():
        lm, rm = layer(m)
        for line, imp in imports_of(path, m):
            if imp not in MODULES:
                continue
            li, ri = layer(imp)
            if li != lm and ri >= rm:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {m} ({lm}) imports {imp} ({li})")
    assert not bad, "\n".join(bad)


def test_agents_never_import_the_truth():
    bad = []
    for m, path in MODULES.items():
        if not m.startswith("setfleet.agents"):
            continue
        for line, imp in imports_of(path, m):
            if imp.startswith(TRUTH) or (imp.startswith("setfleet.world") and imp != "setfleet.world.sensor"):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {imp}")
    assert not bad, "\n".join(bad)


def test_no_cycle_between_modules():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle)


def test_no_cycle_between_packages():
    """A package is a module's folder; a subpackage counts as part of its parent, so
    only imports between unrelated packages make the edges."""
    def package(m: str) -> str:
        return m if MODULES[m].name == "__init__.py" else m.rsplit(".", 1)[0]

    def related(a: str, b: str) -> bool:
        return a == b or a.startswith(b + ".") or b.startswith(a + ".")

    g: dict[str, set[str]] = {}
    for m, deps in graph().items():
        g.setdefault(package(m), set())
        for d in deps:
            if not related(package(m), package(d)):
                g[package(m)].add(package(d))
                g.setdefault(package(d), set())
    cycle = find_cycle(g)
    assert cycle is None, " -> ".join(cycle)


def test_the_checks_catch_what_they_are_for():
    """The rules above on made-up graphs, so a rule that passes vacuously is caught."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    assert layer("setfleet.protocol.scenario.model")[0] == "scenario"
    assert layer("setfleet.protocol.keys")[0] == "protocol"
    assert layer("setfleet.world.sensor")[0] == "sensor"
    assert layer("setfleet.world.targets")[0] == "world"
    assert layer("setfleet.agents.node")[1] == layer("setfleet.world.node")[1]


@pytest.mark.parametrize("folder", FOLDERS)
def test_no_module_over_500_lines(folder):
    """A module over 500 lines holds more than one thing: a prompt to cut it at its
    seams, as the quality bench was (runs, report, plots and its command line)."""
    big = [str(p.relative_to(ROOT)) for p in (ROOT / folder).rglob("*.py")
           if len(p.read_text(encoding="utf-8").splitlines()) > 500]
    assert not big, big
