"""The package's shape (issue 13): no import cycle, dependencies one way, modules and functions short.

Imports are read from the source (``ast``), module-level and inside functions alike, so a cycle
hidden behind a deferred import is found too. ``TYPE_CHECKING`` imports are left out: they never run.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import ClassVar  # at module level, where dataclasses look for it in string annotations

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "discrl"
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 60

# The layers, lowest first: a module may import from its own layer or below, never above.
LAYERS: list[set[str]] = [
    {"estimators", "objectives", "normalization", "policy", "replay", "config", "signals", "statistics", "threads",
     "checkpoint", "version", "aggregate", "locks"},
    {"algorithms", "envs", "evaluation", "run_folder", "folder_checks", "callbacks", "manifest", "peer_settings"},
    {"rollout", "prepare", "update", "background", "observers", "runs", "resample"},
    {"trainer", "peers"},
    {"plotting", "sweep", "report", "status", "equal_steps"},
    {"cluster"},
    {"cli"},
]
LAYER = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def imports_of(path: Path) -> set[str]:
    """The ``discrl`` modules that ``path`` imports anywhere (outside ``if TYPE_CHECKING:``)."""
    tree = ast.parse(path.read_text())
    skipped = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and _is_type_checking(node)
               for n in ast.walk(node)}
    found = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "discrl":
            if node.module == "discrl":  # from discrl import trainer / __version__
                found |= {a.name for a in node.names if (PACKAGE / f"{a.name}.py").exists()}
                found.add("__init__")
            else:
                found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("discrl.")}
            found |= {"__init__" for a in node.names if a.name == "discrl"}
    return found - {path.stem}


GRAPH = {p.stem: imports_of(p) for p in PACKAGE.glob("*.py")}


def test_every_module_has_a_layer() -> None:
    assert set(GRAPH) - {"__init__"} == set(LAYER)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (module -> the modules it imports) as a path that ends where it starts,
    or None where there is none: a depth-first search that meets a module already on its path."""
    state: dict[str, int] = {}  # 1: on the path, 2: done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path, node, nxt]
            if nxt not in state and (cycle := visit(nxt, [*path, node])):
                return cycle
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node, [])):
            return cycle
    return None


def test_no_import_cycle() -> None:
    cycle = find_cycle({k: v - {"__init__"} for k, v in GRAPH.items() if k != "__init__"})
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


@pytest.mark.parametrize("module", sorted(set(GRAPH) - {"__init__"}))
def test_dependencies_run_one_way(module: str) -> None:
    upward = {m for m in GRAPH[module] - {"__init__"} if LAYER[m] > LAYER[module]}
    assert not upward, f"{module} (layer {LAYER[module]}) imports {sorted(upward)} from a higher layer"
    if module != "cli":
        assert "__init__" not in GRAPH[module], f"{module} imports the package's __init__ (the top of the graph)"


def test_the_cycle_finder_finds_a_cycle(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("def f():\n    from discrl.b import g\n")
    (tmp_path / "b.py").write_text("from discrl.a import f\n")
    graph = {"a": imports_of(tmp_path / "a.py"), "b": imports_of(tmp_path / "b.py")}
    assert graph == {"a": {"b"}, "b": {"a"}}
    assert find_cycle(graph) == ["a", "b", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None  # shared, not circular


def _says_why(doc: str | None) -> bool:
    return bool(doc) and "lines because" in doc


@pytest.mark.parametrize("path", sorted(PACKAGE.glob("*.py")), ids=lambda p: p.name)
def test_modules_and_functions_are_short_or_say_why(path: Path) -> None:
    tree = ast.parse(path.read_text())
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES or _says_why(ast.get_docstring(tree)), f"{path.name}: {lines} lines"
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            assert length <= MAX_FUNCTION_LINES or _says_why(ast.get_docstring(node)), (
                f"{path.name}: {node.name} is {length} lines")


def test_a_variant_is_a_settings_class_and_a_registry_entry(tmp_path: Path, monkeypatch, capsys) -> None:
    """docs/architecture.md's example: DISC with GAE as an algorithm of its own, from the command line on."""
    import json
    from dataclasses import dataclass

    from discrl import DISCSettings, Trainer
    from discrl.algorithms import ALGORITHMS
    from discrl.cli import main

    @dataclass
    class DISCGAESettings(DISCSettings):
        estimator: str = "gae"
        algo: ClassVar[str] = "disc-gae"
        label: ClassVar[str] = "DISC (GAE)"

    monkeypatch.setitem(ALGORITHMS, "disc-gae", DISCGAESettings)
    out = tmp_path / "run"
    tiny = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=2", "eval_max_steps=400"]
    args = ["train", "--algo", "disc-gae", "--env", "Pendulum-v1", "--timesteps", "128", "--out", str(out),
            "--no-progress"]
    assert main([*args, *(x for item in tiny for x in ("--set", item))]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "disc-gae" and config["settings"]["estimator"] == "gae"
    model = Trainer.load(out / "checkpoints" / "final.pt")
    assert type(model.settings) is DISCGAESettings and model.num_timesteps == 128
    model.close()
    capsys.readouterr()
    assert main(["table", str(out)]) == 0
    assert "| DISC (GAE) (" in capsys.readouterr().out  # then the tiny settings


def test_the_readme_layout_names_every_module() -> None:
    readme = (PACKAGE.parents[1] / "README.md").read_text()
    layout = readme[readme.index("## Layout") : readme.index("## Results")]
    missing = [p.name for p in sorted(PACKAGE.glob("*.py")) if p.name != "__init__.py" and f" {p.name} " not in layout]
    assert not missing, f"README's Layout section does not name {missing}"


def test_the_command_line_and_the_report_load_without_torch() -> None:
    """``discrl --help``, ``table``, ``plot`` and ``report`` answer without the second that torch takes to import."""
    import subprocess
    import sys

    code = ("import sys, discrl.cli, discrl.report, discrl.plotting, discrl.status; "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert loaded.strip() == "[]", loaded


def test_the_package_lists_its_public_names_and_loads_them_on_first_use() -> None:
    import discrl

    public = [name for name in dir(discrl) if not name.startswith("_")]
    assert public == sorted(set(discrl.__all__) - {"__version__"})  # no importlib, Any, TYPE_CHECKING
    assert all(getattr(discrl, name) is not None for name in public)
    with pytest.raises(AttributeError, match="no attribute 'Trainers'"):
        discrl.Trainers  # noqa: B018
