"""The package layering of docs/architecture.md, checked on the source (every import, also inside functions):

utils import nothing of chip; robot/assets/sim/motion/context/models never import envs, policies, algorithms,
stages, baselines, eval or pipeline; models never import sim or envs; policies never import algorithms (issue 32);
policies and algorithms never import stages;
the baselines sit at the level of the stages (they may import stages, envs, policies, algorithms, models, ...,
never pipeline or export); the pipeline runner imports none of the layers it launches as subprocesses (of the
baselines only their names and kinds, ``chip.baselines``, and the tables' run ids, ``chip.baselines.tables``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

CHIP = Path(__file__).parents[1] / "chip"
HIGH = {"envs", "policies", "algorithms", "stages", "baselines", "eval", "pipeline", "export"}
FORBIDDEN = {
    "utils": {"*"},
    "robot": HIGH,
    "assets": HIGH,
    "sim": HIGH,
    "motion": HIGH,
    "context": HIGH,
    "models": HIGH | {"sim"},
    "policies": {"algorithms", "stages", "baselines", "eval", "pipeline", "export"},
    "algorithms": {"stages", "baselines", "eval", "envs", "pipeline", "export"},
    "envs": {"policies", "algorithms", "stages", "baselines", "eval", "pipeline", "export"},
    "stages": {"pipeline", "export"},
    "eval": {"stages", "baselines", "pipeline", "export"},
    # the baselines sit at the level of the stages (issue 31): trained and evaluated by the stages' commands
    "baselines": {"pipeline", "export"},
    # deployment exports sit above the policies and are imported by nothing of chip
    "export": {"sim", "envs", "algorithms", "stages", "baselines", "eval", "pipeline"},
    # the runner launches the stages as subprocesses: it imports none of the layers that run them
    "pipeline": {"sim", "envs", "models", "policies", "algorithms", "stages", "eval", "export"},
}


def chip_imports(path: Path) -> set[str]:
    """First sub-package of every ``chip.X`` module the file imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = (
            [a.name for a in node.names]
            if isinstance(node, ast.Import)
            else [node.module or ""]
            if isinstance(node, ast.ImportFrom) and node.level == 0
            else []
        )
        for name in names:
            parts = name.split(".")
            if parts[0] == "chip" and len(parts) > 1:
                found.add(parts[1])
            elif parts[0] == "chip":
                found.add("<chip>")
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_lower_layers_never_import_higher_ones(package):
    bad = {}
    for path in sorted((CHIP / package).rglob("*.py")):
        imported = chip_imports(path) - {package}
        hits = imported if "*" in FORBIDDEN[package] else imported & FORBIDDEN[package]
        if hits:
            bad[str(path.relative_to(CHIP.parent))] = sorted(hits)
    assert not bad, f"chip/{package} imports higher layers: {bad}"


PIPELINE_MAY_READ = {"chip.baselines", "chip.baselines.tables"}  # names, kinds, run ids: no torch, no stage code


def test_the_pipeline_reads_only_the_baselines_names_and_table_ids():
    graph = module_graph()
    reached = {
        m
        for mod, deps in graph.items()
        if mod.startswith("chip.pipeline")
        for m in deps
        if m.startswith("chip.baselines")
    }
    assert reached and reached <= PIPELINE_MAY_READ, reached
    for mod in PIPELINE_MAY_READ:  # and those import nothing of chip but utils
        assert all(d.startswith("chip.utils") for d in graph[mod]), (mod, graph[mod])


def test_the_checker_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from chip.stages.stage1 import train\n    import chip.envs.core\n")
    assert chip_imports(f) == {"stages", "envs"}


def test_no_stage_imports_another():
    """The stage files are wiring over ``chip.stages.run_control``: none imports another stage's module."""
    stages = {p.stem for p in (CHIP / "stages").glob("stage[0-9].py")}
    bad = {}
    for name in sorted(stages):
        found = set()
        for node in ast.walk(ast.parse((CHIP / "stages" / f"{name}.py").read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            else:
                continue
            found |= {m.split(".")[2] for m in mods if m.startswith("chip.stages.") and m.count(".") >= 2}
        if hits := (found & stages) - {name}:
            bad[name] = sorted(hits)
    assert stages == {"stage1", "stage2", "stage3"} and not bad, bad


def test_scripts_use_only_the_stages_public_names():
    """A script imports from a stage module only the names of its ``__all__`` (issue 32: no reaching in)."""
    public = {}
    for path in (CHIP / "stages").glob("stage[0-9].py"):
        tree = ast.parse(path.read_text())
        public[f"chip.stages.{path.stem}"] = next(
            set(ast.literal_eval(n.value))
            for n in tree.body
            if isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in n.targets)
        )
    bad = {}
    for path in sorted((CHIP.parent / "scripts").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in public:
                if hits := {a.name for a in node.names} - public[node.module]:
                    bad.setdefault(str(path.relative_to(CHIP.parent)), set()).update(hits)
    assert len(public) == 3 and not bad, bad


def module_graph() -> dict[str, set[str]]:
    """``{module: modules of chip it imports}`` over every file of chip/ (imports inside functions included)."""
    mods = {
        ".".join(p.relative_to(CHIP.parent).with_suffix("").parts).removesuffix(".__init__"): p
        for p in CHIP.rglob("*.py")
    }
    graph = {}
    for mod, path in mods.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:  # ``from pkg import submodule``: the submodule
                names = [
                    f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else node.module for a in node.names
                ]
            else:
                continue
            found |= {n for n in names if n in mods and n != mod and not mod.startswith(n + ".")}
        graph[mod] = found
    return graph


def import_loops(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_import_loops():
    assert import_loops(module_graph()) == []


def test_the_loop_finder_sees_a_loop_through_a_function_level_import():
    assert import_loops({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_loops({"a": {"b"}, "b": set()}) == []


def test_the_module_graph_follows_submodule_imports():
    graph = module_graph()
    assert "chip.stages.stage2" in graph["chip.stages"]  # ``from chip.stages import stage2`` inside ``run``
    assert "chip.envs.tasks.context" in graph["chip.envs.tasks.command"]  # a function-level import
