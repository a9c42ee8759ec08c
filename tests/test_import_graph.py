"""The package's import graph, read from the source with ast: no import circle anywhere in agopp.*,
no underscore-private name imported from another module, and benchmarks/ (which measure the
package, never part of it) take nothing from a CLI module.

Every import statement counts, at module level or inside a function (a lazy import still ties
two modules together). An edge goes to the module a statement names: `from .post import nms`
names agopp.runtime.post.nms; a package's own __init__ is not added for each of its submodules.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"agopp.runtime": ROOT / "runtime", "agopp.trainer": ROOT / "trainer", "agopp.export": ROOT / "export"}


def package_modules() -> dict[str, Path]:
    """agopp module name -> its file, for every .py file of the three packages."""
    out = {}
    for name, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [name, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports_of(path: Path, module: str, modules: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(target module, names imported from it, line) for each agopp import in the file."""
    is_package = path.name == "__init__.py"
    package = module if is_package else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name.startswith("agopp.")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("agopp."):
                continue
            names = [a.name for a in node.names]
            # `from pkg import submodule`: the edge goes to the submodule
            subs = [n for n in names if f"{target}.{n}" in modules]
            out += [(f"{target}.{n}", [], node.lineno) for n in subs]
            rest = [n for n in names if n not in subs]
            if rest:
                out.append((target, rest, node.lineno))
    return out


def import_graph() -> tuple[dict[str, set[str]], list[str]]:
    modules = package_modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    private = []
    for module, path in modules.items():
        for target, names, line in imports_of(path, module, modules):
            if target != module:
                graph[module].add(target)
            private += [f"{path.relative_to(ROOT)}:{line}: {n} from {target}" for n in names
                        if n.startswith("_") and target != module]
    return graph, private


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return path[path.index(t):] + [t]
            if t not in state:
                found = visit(t)
                if found:
                    return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_find_cycle_finds_a_circle_and_passes_a_tree():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_sees_relative_and_lazy_imports():
    graph, _ = import_graph()
    # relative, at module level
    assert "agopp.runtime.post.nms" in graph["agopp.runtime.post.postprocess"]
    # lazy, inside a function (the camera is imported only when asked for)
    assert "agopp.runtime.sources.camera_oak" in graph["agopp.runtime.sources.from_args"]


def test_no_import_circle():
    graph, _ = import_graph()
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_no_private_name_imported_across_modules():
    _, private = import_graph()
    assert not private, "private names imported from another module:\n" + "\n".join(private)


def test_benchmarks_import_no_cli_module():
    modules = package_modules()
    bad = []
    for path in sorted((ROOT / "benchmarks").glob("*.py")):
        for target, names, line in imports_of(path, f"benchmarks.{path.stem}", modules):
            if target.endswith(".cli"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {target}")
    assert not bad, "benchmarks import a CLI module:\n" + "\n".join(bad)
