"""The package's layout, by its imports (every import statement, function-level ones included): no import circles
among the modules of mjx_gap; the library below the command lines (mjx_gap.train, mjx_gap.viz) never imports them;
no algorithm imports another (they share the services mjx_gap.config, .policy, .rundir and .evaluation); the
checkout's train/ and viz/ are `python -m` shims that run the package's modules and import nothing of the project,
and the installed package is mjx_gap alone."""

import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _modules() -> dict[str, str]:
    mods = {}
    for top in ("mjx_gap", "train", "viz"):
        for folder, _, files in os.walk(os.path.join(ROOT, top)):
            for f in files:
                if f.endswith(".py"):
                    name = os.path.relpath(os.path.join(folder, f), ROOT)[:-3].replace(os.sep, ".")
                    mods[name.removesuffix(".__init__")] = os.path.join(folder, f)
    return mods


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports."""
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        deps = set()
        with open(path) as f:
            tree = ast.parse(f.read())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps |= {f"{node.module}.{a.name}" for a in node.names} | {node.module}
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_planted_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles_and_the_layers_hold():
    graph = import_graph()
    assert "mjx_gap.algos.qpg.train" in graph and "mjx_gap.policy" in graph["mjx_gap.algos.qpg.train"]
    assert cycles(graph) == []
    outside = sorted(
        (m, d) for m, deps in graph.items() if m.startswith("mjx_gap") for d in deps if not d.startswith("mjx_gap")
    )
    assert outside == [], outside
    cli = ("mjx_gap.train", "mjx_gap.viz")
    upward = sorted((m, d) for m, deps in graph.items() if not m.startswith(cli) for d in deps if d.startswith(cli))
    assert upward == [], upward
    algo = lambda m: m.split(".")[2] if m.startswith("mjx_gap.algos.") and m.count(".") >= 2 else None  # noqa: E731
    across = sorted((m, d) for m, deps in graph.items() for d in deps if algo(m) and algo(d) and algo(m) != algo(d))
    assert across == [], across


def test_the_checkout_scripts_are_shims_and_only_mjx_gap_is_installed():
    graph = import_graph()
    for top in ("train", "viz"):
        names = [m for m in graph if m.split(".")[0] == top and m != top]
        assert names, top
        for m in names:
            assert graph[m] == set(), (m, graph[m])
            with open(os.path.join(ROOT, *m.split(".")) + ".py") as f:
                assert f'runpy.run_module("mjx_gap.{m}"' in f.read(), m
            assert "mjx_gap." + m in graph, m  # the module it runs exists
    with open(os.path.join(ROOT, "pyproject.toml")) as f:
        assert 'include = ["mjx_gap*"]' in f.read()
