"""Architecture rules: fusion's API is torch-free, the light commands stay light, and the layers show."""

import ast
import json
import subprocess
import sys
from pathlib import Path

PROBE = ("import sys; {stmt}; "
         "print(__import__('json').dumps(sorted(m for m in sys.modules if m.split('.')[0] in {mods!r})))")


def _loaded(stmt: str, mods=("torch", "scipy", "gtsam")) -> set[str]:
    """Top-level packages among ``mods`` that ``stmt`` imports in a fresh interpreter."""
    out = subprocess.run([sys.executable, "-c", PROBE.format(stmt=stmt, mods=set(mods))], capture_output=True,
                         text=True, check=True)
    return {m.split(".")[0] for m in json.loads(out.stdout.strip().splitlines()[-1])}


def test_fusion_imports_no_torch():
    assert "torch" not in _loaded("import fusion, fusion.engine, fusion.smoother, fusion.drift")
    # what `pureacl smooth LOG` loads: gtsam only (the gates' chi-square quantiles need no scipy)
    assert _loaded("import fusion.engine, fusion.smoother") == {"gtsam"}


def test_covariance_helper_and_geo_origin_import_no_torch():
    assert "torch" not in _loaded("import pureacl.geometry.covariance; from pureacl.geometry import GeoOrigin")


def test_smooth_help_imports_nothing_heavy():
    stmt = ("from pureacl.app.cli import main\ntry:\n    main(['smooth', '--help'])\nexcept SystemExit:\n    pass")
    assert _loaded(f"exec({stmt!r})") == set()


# ----------------------------------------------------------------------------- layering by parsing imports
ROOT = Path(__file__).resolve().parents[2]
LIBRARY = ["pureacl/geometry", "pureacl/data", "pureacl/model", "pureacl/sim", "pureacl/train"]


def _statements(path: Path, runtime_only: bool = False) -> tuple[list[str], list[ast.AST]]:
    """(``path``'s package as name parts, its import statements anywhere in the file; ``runtime_only``: those
    under ``if TYPE_CHECKING`` left out)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    package = [p for p in (parts if parts[-1] == "__init__" else parts[:-1]) if p != "__init__"]
    found: list[ast.AST] = []

    def visit(node: ast.AST) -> None:
        if runtime_only and isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return package, found


def _from_module(package: list[str], node: ast.ImportFrom) -> str:
    """The module of ``from X import ...`` (relative imports resolved against ``package``)."""
    base = package[: len(package) - node.level + 1] if node.level else []
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path) -> list[str]:
    """Absolute module names ``path`` imports (relative imports resolved against its package)."""
    package, nodes = _statements(path)
    out = []
    for node in nodes:
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        else:
            mod = _from_module(package, node)
            out += [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
    return out


def _violations(folders: list[str], banned: tuple[str, ...]) -> list[str]:
    bad = []
    for folder in folders:
        for f in sorted((ROOT / folder).rglob("*.py")):
            for m in _imports(f):
                if any(m == b or m.startswith(b + ".") for b in banned):
                    bad.append(f"{f.relative_to(ROOT)} imports {m}")
    return bad


def test_library_layers_import_no_fusion_service_or_app():
    assert _violations(LIBRARY, ("fusion", "service", "pureacl.app")) == []


def test_fusion_imports_no_torch_model_or_app():
    assert _violations(["fusion"], ("torch", "pureacl.model", "pureacl.app", "service")) == []


def test_service_never_imports_the_application():
    assert _violations(["service"], ("pureacl.app",)) == []


def test_application_layer_uses_plain_imports():
    """No importlib strings in the CLI and the application modules: their imports say what they use."""
    assert _violations(["pureacl/app"], ("importlib",)) == []
    assert "importlib" not in (ROOT / "pureacl/cli.py").read_text()


def test_the_import_parser_resolves_relative_imports():
    assert "pureacl.model.optimizer" in _imports(ROOT / "pureacl/model/pureacl.py")
    assert "fusion.factors" in _imports(ROOT / "fusion/engine.py")
    assert "pureacl.config.load_config" not in _imports(ROOT / "pureacl/app/cli.py")


# ----------------------------------------------------------------------------- no import cycles
def _runtime_imports(path: Path, known: set[str]) -> set[str]:
    """Project modules ``path`` imports at run time (module level or inside functions; ``if TYPE_CHECKING``
    blocks left out); ``from pkg import name`` counts as ``pkg.name`` where that is a module."""
    package, nodes = _statements(path, runtime_only=True)
    out: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        else:
            mod = _from_module(package, node)
            out.update(f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names)
    return out & known


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def test_no_import_cycles_even_through_deferred_imports():
    files = {}
    for pkg in ("pureacl", "fusion", "service"):
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph = {m: _runtime_imports(f, set(files)) for m, f in files.items()}
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]   # the checker finds one
    assert _cycles(graph) == []
