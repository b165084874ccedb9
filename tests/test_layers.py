"""cpgplan's imports run one way, down the paper's layers (issue 17):

    base (errors, geodesy, poses, textfile, cliargs) <- airspace <- arcs <- graph <- query <- top (config, plotting, cli)

Read from the source with :mod:`ast` (nothing is imported), every import statement counts, also
those inside functions and under ``TYPE_CHECKING``. A module may import from its own layer or a
lower one, never a higher one; and no chain of module-level imports may lead back to where it
started (an import cycle, which only works by the order modules happen to be loaded in).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "cpgplan"
LAYERS = ("base", "airspace", "arcs", "graph", "query", "top")
BASE = {"errors", "geodesy", "poses", "textfile", "cliargs"}
TOP = {"__init__", "config", "plotting", "cli"}  # cpgplan/__init__ re-exports every layer's public names


def layer_of(module: str) -> str | None:
    """The layer of ``cpgplan.x[.y]``; None for a top-level module no layer names (a new one: put it in one)."""
    parts = module.split(".")[1:] or ["__init__"]
    head = parts[0]
    if head in LAYERS[1:-1]:
        return head
    if head in BASE:
        return "base"
    if head in TOP:
        return "top"
    return None


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(tree: ast.Module, module: str, is_package: bool, known: set[str]):
    """(imported module, line, at module level) for every import of a cpgplan module in ``tree``."""
    out = []

    def visit(node, in_function: bool):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            # `from cpgplan.query import search` imports the module cpgplan.query.search
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
            targets = subs if len(subs) == len(node.names) else [base] + subs
        for t in targets:
            if t == "cpgplan" or t.startswith("cpgplan."):
                out.append((t, node.lineno, not in_function))
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, False)
    return out


def scan(root: Path = PACKAGE) -> dict[str, dict]:
    """Module name -> {"layer", "imports": [(module, line, at module level)]} for every file under ``root``."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    known = set(files)
    out = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        out[mod] = {"layer": layer_of(mod), "path": path,
                    "imports": imports(tree, mod, path.name == "__init__.py", known)}
    return out


def upward(modules: dict[str, dict]) -> list[str]:
    """Every import of a higher layer, and every module outside the layers."""
    bad = []
    for mod, info in modules.items():
        if info["layer"] is None:
            bad.append(f"{mod}: in no layer (add it to a layer folder, or to BASE/TOP in tests/test_layers.py)")
            continue
        for target, line, _ in info["imports"]:
            tl = layer_of(target)
            if tl is not None and LAYERS.index(tl) > LAYERS.index(info["layer"]):
                bad.append(f"{mod}:{line} ({info['layer']}) imports {target} ({tl}): upward")
    return bad


def cycles(modules: dict[str, dict]) -> list[list[str]]:
    """Import cycles through module-level imports (lazy imports inside functions do not count)."""
    edges = {m: sorted({t for t, _, top in info["imports"] if top and t in modules and t != m})
             for m, info in modules.items()}
    found, state = [], {}

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for t in edges[m]:
            if state.get(t) == 1:
                found.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in edges:
        if m not in state:
            visit(m, [])
    # a package's __init__ importing its own modules is not a cycle of theirs
    return [c for c in found if not any(a.startswith(b + ".") or b.startswith(a + ".") for a, b in zip(c, c[1:]))]


def test_no_module_imports_a_higher_layer():
    assert upward(scan()) == []


def test_no_import_cycles():
    assert cycles(scan()) == []


def test_every_layer_is_a_folder_with_modules():
    mods = scan()
    for layer in LAYERS[1:-1]:
        assert sum(m.startswith(f"cpgplan.{layer}.") for m in mods) >= 3, layer


def test_public_names_are_re_exported_from_the_package():
    import cpgplan
    from cpgplan import Planner  # noqa: F401  (what user code writes)

    for name in cpgplan.__all__:
        obj = getattr(cpgplan, name)
        assert obj.__name__ == name, name


def test_the_check_finds_an_upward_import_and_a_cycle(tmp_path):
    """The checks themselves: a made-up package with an airspace module importing the graph layer."""
    root = tmp_path / "cpgplan"
    for rel, text in {"__init__.py": "", "errors.py": "",
                      "airspace/__init__.py": "", "airspace/a.py": "from cpgplan.graph.g import G\n",
                      "graph/__init__.py": "", "graph/g.py": "from cpgplan.airspace import a\nG = 1\n",
                      "graph/h.py": "def f():\n    from cpgplan.query.q import Q\n",
                      "query/__init__.py": "", "query/q.py": "from cpgplan.errors import *\n",
                      "stray.py": ""}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    mods = scan(root)
    bad = upward(mods)
    assert any("cpgplan.airspace.a:1" in b and "cpgplan.graph.g" in b for b in bad)
    assert any("cpgplan.graph.h:2" in b and "cpgplan.query.q" in b for b in bad)  # lazy imports count too
    assert any(b.startswith("cpgplan.stray: in no layer") for b in bad)
    assert len(bad) == 3
    assert cycles(mods) == [["cpgplan.airspace.a", "cpgplan.graph.g", "cpgplan.airspace.a"]]
