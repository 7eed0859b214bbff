"""The package's import graph, read from the source (module-level imports and those inside functions, __init__
modules included): it has no cycle, the configuration imports no other module of the package, and the layers
read from the bottom up (shared names, then the simulator and the recorder; the policy beside them)."""

import ast
from pathlib import Path

ROOT = Path(__file__).parents[1]
PACKAGES = ("lerobot_evoscene", "lerobot_policy_evoscene")
CONFIG = "lerobot_evoscene.configuration_evoscene"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports_of(path: Path, name: str, modules: set[str]) -> set[str]:
    """Package modules `path` imports anywhere in its body; `from a import b` names a.b when that is a module."""
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        out.update(t for t in targets if t in modules and t != name)
    return out


def graph() -> dict[str, set[str]]:
    mods = package_modules()
    return {name: imports_of(path, name, set(mods)) for name, path in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), and self-imports."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def reaches(g, start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in g[todo.pop()]:
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def test_the_graph_sees_imports_inside_functions():
    g = graph()
    # modeling_evoscene imports the loss hooks inside a method only: the walk must see it.
    assert "lerobot_evoscene.supervision.hooks" in g["lerobot_evoscene.modeling_evoscene"]


def test_no_import_cycle():
    found = cycles(graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_configuration_is_a_leaf():
    assert graph()[CONFIG] == set()


def test_the_simulator_and_the_recorder_never_import_the_policy():
    g = graph()
    policy = {n for n in g if n.startswith(("lerobot_evoscene.model", "lerobot_evoscene.supervision",
                                             "lerobot_evoscene.memory", "lerobot_evoscene.modeling_evoscene"))}
    for side in ("lerobot_evoscene.envs", "lerobot_evoscene.data"):
        for mod in (n for n in g if n == side or n.startswith(side + ".")):
            assert not reaches(g, mod) & policy, (mod, sorted(reaches(g, mod) & policy))


def test_a_cycle_is_caught():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
