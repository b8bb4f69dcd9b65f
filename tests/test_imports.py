"""No import cycles among the modules of pronto_jax.

The import graph is read from the source (``ast``): every ``import`` and ``from … import``
of a pronto_jax module, at the top of a file or inside a function (an import moved into a
function to dodge a cycle is still a cycle of the design).  ``from pkg import name`` is an
edge to the module ``pkg.name`` when that is a module, else to ``pkg`` itself; the implicit
import of a module's parent packages is not an edge (every submodule would otherwise form
a cycle with its package's ``__init__``).
"""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def module_files(package_dir: pathlib.Path, package: str) -> dict:
    """``{dotted module name: path}`` of every ``.py`` file under ``package_dir``."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([package] + parts)] = path
    return out


def import_graph(package_dir: pathlib.Path, package: str) -> dict:
    """``{module: set of modules of the same package it imports}``."""
    modules = module_files(package_dir, package)
    graph = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        here = name if is_pkg else name.rpartition(".")[0]  # the package a relative import starts from
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in modules:
                        edges.add(a.name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                if src != package and not src.startswith(package + "."):
                    continue
                for a in node.names:
                    sub = f"{src}.{a.name}"
                    edges.add(sub if sub in modules else src)
        edges.discard(name)
        graph[name] = {e for e in edges if e in modules}
    return graph


def find_cycle(graph: dict):
    """One import cycle ``[a, b, …, a]`` of ``graph``, or None."""
    state = {}  # 1: on the current path, 2: done
    path = []

    def visit(v):
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_pronto_jax_has_no_import_cycle():
    graph = import_graph(ROOT / "pronto_jax", "pronto_jax")
    assert "pronto_jax.missions.dispatch" in graph and len(graph) > 20  # the scan found the package
    # the dispatcher imports both solvers of missions, and neither imports it
    assert {"pronto_jax.missions.plan", "pronto_jax.missions.waypoints"} <= graph["pronto_jax.missions.dispatch"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _write(root, files):
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


@pytest.mark.parametrize("b_text", [
    "from . import a\n",  # at the top
    "def f():\n    from .a import g\n    return g\n",  # inside a function: still a cycle
    "import pkg.sub.a\n",  # absolute
])
def test_cycle_finder_finds_a_cycle(tmp_path, b_text):
    _write(tmp_path, {"pkg/__init__.py": "", "pkg/sub/__init__.py": "from .a import g\n",
                      "pkg/sub/a.py": "from . import b\ndef g():\n    pass\n", "pkg/sub/b.py": b_text})
    graph = import_graph(tmp_path / "pkg", "pkg")
    assert find_cycle(graph) in (["pkg.sub.a", "pkg.sub.b", "pkg.sub.a"], ["pkg.sub.b", "pkg.sub.a", "pkg.sub.b"])


def test_cycle_finder_accepts_a_package_importing_its_modules(tmp_path):
    # a submodule's implicit import of its parent package is not a cycle; nor is "from .. import x"
    # of a sibling module
    _write(tmp_path, {"pkg/__init__.py": "from .a import f\nfrom .sub import g\n", "pkg/a.py": "def f(): pass\n",
                      "pkg/sub/__init__.py": "from .. import a\ndef g(): pass\n"})
    graph = import_graph(tmp_path / "pkg", "pkg")
    assert graph["pkg.sub"] == {"pkg.a"}
    assert find_cycle(graph) is None


def test_pronto_bench_has_no_import_cycle():
    graph = import_graph(ROOT / "benchmarks", "pronto_bench")
    assert "pronto_bench.profile" in graph and "pronto_bench.cli" in graph
    assert "pronto_bench.cli" not in graph["pronto_bench.profile"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


#: pronto_jax's layers, lowest first: a module may import its own layer and the ones before it.
LAYERS = ["runtime", "core", "diff", "ocean", "vehicles", "missions", "app"]


def layer_violations(graph: dict, package: str, layers=LAYERS) -> list:
    """``[(importer, imported)]`` for every edge from a layer to a higher one, or from inside a
    layer to the package's own ``__init__`` (the facade is for users, not for the layers)."""
    rank = {name: i for i, name in enumerate(layers)}

    def layer(module):
        parts = module.split(".")
        return rank.get(parts[1]) if len(parts) > 1 else None

    bad = []
    for a, edges in graph.items():
        la = layer(a)
        if la is None:
            continue
        for b in edges:
            lb = layer(b)
            if b == package or (lb is not None and lb > la):
                bad.append((a, b))
    return sorted(bad)


def test_every_module_sits_in_a_layer():
    files = module_files(ROOT / "pronto_jax", "pronto_jax")
    loose = [m for m in files if m != "pronto_jax" and m.split(".")[1] not in LAYERS]
    assert not loose, f"modules outside the layers {LAYERS}: {loose}"


def test_no_layer_imports_a_higher_one():
    graph = import_graph(ROOT / "pronto_jax", "pronto_jax")
    bad = layer_violations(graph, "pronto_jax")
    assert not bad, "imports against the layers: " + ", ".join(f"{a} -> {b}" for a, b in bad)


def test_layer_rule_finds_an_upward_import(tmp_path):
    _write(tmp_path, {"pkg/__init__.py": "", "pkg/core/__init__.py": "", "pkg/app/__init__.py": "",
                      "pkg/app/cli.py": "from pkg.core import solver\n",
                      "pkg/core/solver.py": "def f():\n    from pkg.app import cli\n",
                      "pkg/core/options.py": "from pkg import x\n"})
    graph = import_graph(tmp_path / "pkg", "pkg")
    assert layer_violations(graph, "pkg", ["core", "app"]) == [("pkg.core.options", "pkg"),
                                                               ("pkg.core.solver", "pkg.app.cli")]


_MUTATORS = {"update", "setdefault", "append", "extend", "add", "insert", "register", "__setitem__"}


def import_time_registrations(package_dir: pathlib.Path, package: str) -> list:
    """``[(module, line)]`` where a module, when imported, fills in another module's state: a
    top-level assignment to ``mod.NAME`` / ``mod.NAME[...]`` or a call ``mod.NAME.update(...)``
    (and the other mutators) on a module ``mod`` of the package that it imported, or the same on a
    name it imported from one (``from .a import RULES; RULES["x"] = f``)."""
    modules = module_files(package_dir, package)
    found = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_pkg = path.name == "__init__.py"
        here = name if is_pkg else name.rpartition(".")[0]
        mods, names = set(), set()  # names bound to the package's modules / to objects of them
        for node in tree.body:
            if isinstance(node, ast.Import):
                mods |= {(a.asname or a.name.split(".")[0]) for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom):
                base = here.split(".")[: len(here.split(".")) - (node.level - 1)] if node.level else []
                src = ".".join(base + ([node.module] if node.module else [])) if node.level else (node.module or "")
                if src != package and not src.startswith(package + "."):
                    continue
                for a in node.names:
                    (mods if f"{src}.{a.name}" in modules else names).add(a.asname or a.name)

        def rooted(expr):
            attrs = 0
            while isinstance(expr, (ast.Attribute, ast.Subscript)):
                attrs += isinstance(expr, ast.Attribute)
                expr = expr.value
            return isinstance(expr, ast.Name) and ((expr.id in mods and attrs >= 1) or expr.id in names)

        for node in tree.body:
            targets = []
            if isinstance(node, ast.Assign):
                targets = node.targets
            elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
                targets = [node.target]
            if any(isinstance(t, (ast.Attribute, ast.Subscript)) and rooted(t) for t in targets):
                found.append((name, node.lineno))
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
                f = node.value.func
                if isinstance(f, ast.Attribute) and f.attr in _MUTATORS and rooted(f.value):
                    found.append((name, node.lineno))
    return found


def test_no_module_fills_in_another_at_import():
    found = import_time_registrations(ROOT / "pronto_jax", "pronto_jax")
    assert not found, "registries filled at import: " + ", ".join(f"{m}:{n}" for m, n in found)


@pytest.mark.parametrize("text", ["from . import a\na.RULES['x'] = 1\n", "from . import a\na.RULES.update(x=1)\n",
                                  "import pkg.a as a\na.HOOK = print\n", "from .a import RULES\nRULES['x'] = 1\n"])
def test_registration_finder_finds_a_registry(tmp_path, text):
    _write(tmp_path, {"pkg/__init__.py": "", "pkg/a.py": "RULES = {}\n", "pkg/b.py": text})
    assert import_time_registrations(tmp_path / "pkg", "pkg") == [("pkg.b", 2)]


def test_registration_finder_accepts_own_state(tmp_path):
    _write(tmp_path, {"pkg/__init__.py": "", "pkg/a.py": "RULES = {}\nRULES['x'] = 1\n",
                      "pkg/b.py": "from . import a\nLOCAL = {}\nLOCAL.update(a.RULES)\nx = a.RULES['x']\n"})
    assert import_time_registrations(tmp_path / "pkg", "pkg") == []
