"""The import graph of flexopt is acyclic, between modules and between subpackages.

Every ``import``/``from ... import`` of a flexopt module counts, at any depth (an import inside a
function defers the cost, not the dependency). ``from flexopt.x import name`` is an edge to
``flexopt.x.name`` when that is a module, else to ``flexopt.x``. The registry's name-based
dispatch (``importlib.import_module`` on a string) is not an import statement and is not counted.
Also here: no module imports (or reads as an attribute) a private name of another, no lazy ``__getattr__`` import
workaround, and an import of flexopt's own modules inside a function says why (``# deferred: ...``).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "flexopt"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The flexopt modules that module ``name`` (file ``path``) imports."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.add(sub if sub in known else base)
    return {m for m in found if m == "flexopt" or m.startswith("flexopt.")}


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    graph = {name: _imports(name, path, known) - {name} for name, path in mods.items()}
    # the registry imports the problem runners by name ("module:function" strings): edges too
    registry = ast.parse(mods["flexopt.registry"].read_text())
    for node in ast.walk(registry):
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "PROBLEM_KINDS":
            for v in node.value.values:
                graph["flexopt.registry"].add(v.value.split(":")[0])
    assert graph["flexopt.registry"] & {"flexopt.inversion.problem", "flexopt.pathfollow.problem"}
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None (iterative DFS)."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for start in sorted(graph):
        if state.get(start):
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        state[start] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(child) == 1:
                return path[path.index(child):] + [child]
            elif not state.get(child):
                state[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(graph.get(child, ())))))
    return None


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle in each strongly connected component of ``graph`` that has one."""
    def reach(start):
        seen, todo = set(), [start]
        while todo:
            for child in graph.get(todo.pop(), ()):
                if child not in seen:
                    seen.add(child)
                    todo.append(child)
        return seen

    reaches = {n: reach(n) for n in graph}
    cycles, done = [], set()
    for n in sorted(graph):
        if n in reaches[n] and n not in done:
            component = {m for m in reaches[n] if n in reaches[m]}
            done |= component
            cycles.append(_find_cycle({m: graph[m] & component for m in component}))
    return cycles


def _subpackage(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 2 or (ROOT / parts[-1]).is_dir():
        return ".".join(parts[:2])
    return module


def _collapsed(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for src, dsts in graph.items():
        s = _subpackage(src)
        out.setdefault(s, set()).update(_subpackage(d) for d in dsts)
    return {s: d - {s} for s, d in out.items()}


def test_no_module_imports_the_package_root():
    offenders = sorted(m for m, deps in _graph().items() if "flexopt" in deps and m != "flexopt")
    assert not offenders, f"modules importing the package root 'flexopt': {offenders}"


def test_module_import_graph_is_acyclic():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles between modules:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_subpackage_import_graph_is_acyclic():
    cycles = _cycles(_collapsed(_graph()))
    assert not cycles, "import cycles between subpackages:\n" + "\n".join(" -> ".join(c) for c in cycles)


def _trees():
    return {name: ast.parse(path.read_text(), str(path)) for name, path in _modules().items()}


def test_no_module_imports_a_private_name_of_another():
    found = []
    for name, tree in _trees().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("flexopt")):
                found += [f"{name}:{node.lineno} {a.name}" for a in node.names if a.name.startswith("_")]
    assert not found, f"private names imported from other modules: {found}"


def _call_name(node) -> str | None:
    if not isinstance(node, ast.Call):
        return None
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)


def _setter_name(node) -> str | None:
    """The attribute name a ``setattr``/``__setattr__`` call defines, else None (getattr is a read)."""
    if _call_name(node) in ("setattr", "__setattr__") and len(node.args) > 1 \
            and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
        return node.args[1].value
    return None


def test_no_module_reads_a_private_attribute_defined_elsewhere():
    """``obj._name`` only where ``_name`` is defined (def, class, assignment) in the same module."""
    found = []
    for name, tree in _trees().items():
        own = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                own.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                own.add(node.id)
            elif _setter_name(node) is not None:
                own.add(_setter_name(node))  # object.__setattr__(self, "_x", ...), setattr(obj, "_x", ...)
        found += [f"{name}:{node.lineno} .{node.attr}" for node in ast.walk(tree)
                  if isinstance(node, ast.Attribute) and node.attr.startswith("_")
                  and not node.attr.startswith("__") and node.attr not in own]
        # getattr/hasattr(obj, "_x") reads a private attribute just as obj._x does
        found += [f"{name}:{node.lineno} getattr {node.args[1].value!r}" for node in ast.walk(tree)
                  if _call_name(node) in ("getattr", "hasattr") and len(node.args) > 1
                  and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str)
                  and node.args[1].value.startswith("_") and not node.args[1].value.startswith("__")
                  and node.args[1].value not in own]
    assert not found, f"private attributes read from other modules: {found}"


def test_no_lazy_import_in_a_module_getattr():
    found = []
    for name, tree in _trees().items():
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name == "__getattr__":
                if any(isinstance(n, (ast.Import, ast.ImportFrom)) or (isinstance(n, ast.Attribute)
                       and n.attr == "import_module") for n in ast.walk(node)):
                    found.append(name)
    assert not found, f"lazy imports through a module __getattr__: {found}"


def test_a_deferred_import_of_flexopt_says_why():
    """Inside a function, a flexopt import has a ``# deferred: <reason>`` comment on the line above."""
    found = []
    for name, path in _modules().items():
        lines = path.read_text().splitlines()
        tree = ast.parse("\n".join(lines))
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if id(node) in top or not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
            own = getattr(node, "level", 0) or any(m.startswith("flexopt") for m in mods)
            if own and not lines[node.lineno - 2].strip().startswith("# deferred:"):
                found.append(f"{name}:{node.lineno}")
    assert not found, f"flexopt imports inside functions without a '# deferred: <reason>' comment: {found}"


def test_the_check_finds_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c", "a"}}) == [["a", "b", "a"], ["c", "d", "c"]]
