"""The package's layers: an import graph with no cycle, whose edges point down the layers.

Every import counts, also one inside a function (a lazy import still ties the modules together) and
the reconstructor registry's by-name imports.
"""

import ast
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "real2sim"

# Bottom to top. A module may import any module of a lower layer; within its own layer only modules
# of its own sub-package (recon.* among themselves, ...), and the RecGen backend may import recon. The
# reconstructor registry sits above every backend it names.
LAYERS = [
    ("errors", ["real2sim.errors"]),
    ("files", ["real2sim.jsonfile"]),
    ("base", ["real2sim.geometry", "real2sim.processes", "real2sim.mujoco_setup",
              "real2sim.records", "real2sim.manifest"]),
    ("data and I/O", ["real2sim.capture", "real2sim.cluster", "real2sim.config", "real2sim.outdir",
                      "real2sim.scene"]),
    ("stages", ["real2sim.support", "real2sim.recon", "real2sim.recgen", "real2sim.assets", "real2sim.articulation",
                "real2sim.export", "real2sim.verify"]),
    ("registry", ["real2sim.recon.registry"]),
    ("pipeline", ["real2sim.pipeline", "real2sim.simulation", "real2sim.twin"]),
    ("preview", ["real2sim.preview"]),
    ("tools", ["real2sim.eval", "real2sim.synth", "real2sim.ingest"]),
    ("command line", ["real2sim.cli"]),
    ("library API", ["real2sim"]),  # the package itself: `real2sim.load`, imported lazily
]
ALSO_ALLOWED = {("real2sim.recgen", "real2sim.recon")}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module → the real2sim modules it imports (anywhere in its body)."""
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                for alias in node.names:
                    targets.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base)
            elif isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
        graph[name] = {t for t in targets if t in modules and t != name}
    from real2sim.recon.registry import BACKENDS

    graph["real2sim.recon.registry"] |= {spec.partition(":")[0] for spec in BACKENDS.values()}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def unit(module: str) -> tuple[int, str]:
    """(layer index, sub-package) of a module: the longest listed prefix."""
    best = None
    for level, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            nested = prefix != "real2sim" and module.startswith(prefix + ".")
            if (module == prefix or nested) and (best is None or len(prefix) > len(best[1])):
                best = (level, prefix)
    assert best is not None, f"{module} is in no layer: add it to LAYERS"
    return best


def test_no_import_cycle():
    assert cycles(import_graph()) == []


def wrong_way_imports(graph: dict[str, set[str]]) -> list[str]:
    """Imports of a higher layer, or of another sub-package of the same layer."""
    wrong = []
    for module, targets in sorted(graph.items()):
        level, owner = unit(module)
        for target in sorted(targets):
            t_level, t_owner = unit(target)
            if t_level < level or t_owner == owner or (owner, t_owner) in ALSO_ALLOWED:
                continue
            wrong.append(f"{module} ({LAYERS[level][0]}) imports {target} ({LAYERS[t_level][0]})")
    return wrong


def test_imports_point_down_the_layers():
    assert wrong_way_imports(import_graph()) == []


def test_package_inits_import_nothing():
    """Importing real2sim.recon.base must not import a backend (that is how the old cycle ran); the
    top-level package imports its library API only when asked for it (a function-level import)."""
    for init in PACKAGE.rglob("__init__.py"):
        tree = ast.parse(init.read_text())
        nodes = tree.body if init.parent == PACKAGE else list(ast.walk(tree))
        imports = [n for n in nodes if isinstance(n, (ast.Import, ast.ImportFrom))]
        assert not imports, init


def test_the_checker_finds_a_cycle_and_an_upward_import():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert unit("real2sim.assets.texture") == (4, "real2sim.assets")
    assert unit("real2sim.recon.registry")[0] > unit("real2sim.records")[0]
    assert wrong_way_imports({"real2sim.assets.texture": {"real2sim.recon.base"},  # the old stage → stage
                              "real2sim.geometry.sim3": {"real2sim.capture"},  # base → I/O
                              "real2sim.recgen.backend": {"real2sim.recon.base"},  # allowed
                              "real2sim.pipeline": {"real2sim.assets.texture"}}) == [
        "real2sim.assets.texture (stages) imports real2sim.recon.base (stages)",
        "real2sim.geometry.sim3 (base) imports real2sim.capture (data and I/O)"]


def test_registry_lists_every_backend_the_config_accepts():
    import typing

    from real2sim.config import ReconstructorName
    from real2sim.recon.registry import BACKENDS

    assert set(BACKENDS) == set(typing.get_args(ReconstructorName))


def test_no_function_longer_than_60_lines():
    """Long units hide their steps: outside the command line, no function or method exceeds 60 lines."""
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if module_name(path) == "real2sim.cli":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})")
    assert long == []
