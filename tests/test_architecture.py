"""The package's shape: a folder per layer, dependencies one way, no import cycle, modules and functions short.

Imports are read from the source (``ast``): module-level, inside functions and under ``TYPE_CHECKING``
alike, so that a cycle hidden behind a deferred import, or one that only the type checker sees, is found too.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import ClassVar  # at module level, where dataclasses look for it in string annotations

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "discrl"
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 60

# The layers, lowest first, by folder: a module imports from its own folder or from a folder of a lower
# layer, never from one of its own layer or above (``common`` and ``math`` know nothing of each other).
LAYERS: list[set[str]] = [
    {"common", "math", "version"},  # shared pieces that know nothing of RL; the math as pure functions
    {"algorithms"},  # what makes PPO, PPO-AMBER, DISC and the peers; the registry of names
    {"training"},  # one run: environments, phases, evaluation, observers, run folder, checkpoints, the trainer
    {"peers"},  # Stable-Baselines3's learn under the same protocol and run folder
    {"analysis"},  # reading run folders: groups of seeds, statistics, figures and tables
    {"trackers"},  # MLflow and W&B as training callbacks
    {"sweeps"},  # many runs: the plan, the local pool, Ray, sweep.json, status
    {"cli"},  # the discrl command
]
LAYER = {folder: i for i, layer in enumerate(LAYERS) for folder in layer}
MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__main__.py")


def module_name(path: Path, package: Path = PACKAGE) -> str:
    """``discrl.training.trainer`` for ``src/discrl/training/trainer.py``; a package's ``__init__`` by its folder."""
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def folder_of(name: str) -> str:
    """The layer folder of a module name: ``training`` for ``discrl.training.trainer``, ``version`` for
    ``discrl.version``, ``__init__`` for the package itself."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imports_of(path: Path, package: Path = PACKAGE) -> dict[str, set[str]]:
    """The ``discrl`` modules that ``path`` imports anywhere, each with the names it takes from them."""
    found: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "discrl":
            for alias in node.names:  # `from discrl.training import trainer` imports the module trainer
                sub = f"{node.module}.{alias.name}"
                is_module = (package.parent / Path(*sub.split("."))).with_suffix(".py").exists()
                found.setdefault(sub if is_module else node.module, set()).add("" if is_module else alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "discrl":
                    found.setdefault(alias.name, set()).add("")
    found.pop(module_name(path, package), None)
    return found


GRAPH = {module_name(p): imports_of(p) for p in MODULES}


def test_every_module_lies_in_a_layer_folder() -> None:
    loose = [name for name in GRAPH if folder_of(name) not in LAYER and name != "discrl"]
    assert not loose, f"modules outside the layer folders: {loose}"
    assert {folder_of(name) for name in GRAPH} - {"__init__"} == set(LAYER)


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


def _package_free(graph: dict[str, dict[str, set[str]]]) -> dict[str, set[str]]:
    """The graph without the packages' ``__init__`` files, whose imports re-export their folder's names:
    an import of a package counts as an import of the modules it re-exports from."""
    inits = {name for name in graph if (PACKAGE.parent / Path(*name.split(".")) / "__init__.py").exists()}
    def resolve(target: str) -> set[str]:
        return set(graph.get(target, {})) if target in inits else {target}
    return {name: set().union(*(resolve(t) for t in deps)) if deps else set()
            for name, deps in graph.items() if name not in inits}


def test_no_import_cycle_type_checking_imports_included() -> None:
    cycle = find_cycle(_package_free(GRAPH))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


@pytest.mark.parametrize("module", sorted(set(GRAPH) - {"discrl"}))
def test_dependencies_run_one_way(module: str) -> None:
    here = folder_of(module)
    other = {t for t in GRAPH[module] if folder_of(t) != here}
    upward = sorted(t for t in other if t == "discrl" or LAYER[folder_of(t)] >= LAYER[here])
    assert not upward, f"{module} (layer {LAYER[here]}, {here}/) imports {upward} from its own layer or above"


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_no_module_imports_another_s_private_names(module: str) -> None:
    private = sorted(f"{target}.{name}" for target, names in GRAPH[module].items() for name in names
                     if name.startswith("_") and not name.startswith("__"))
    assert not private, f"{module} imports private names: {private}"


def test_the_checks_find_a_cycle_an_upward_import_and_a_private_name(tmp_path: Path) -> None:
    package = tmp_path / "discrl"
    (package / "math").mkdir(parents=True)
    (package / "training").mkdir()
    (package / "math" / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                           "    from discrl.training.b import g\n")
    (package / "training" / "b.py").write_text("def g():\n    from discrl.math.a import _f\n")
    graph = {module_name(p, package): imports_of(p, package) for p in sorted(package.rglob("*.py"))}
    assert graph == {"discrl.math.a": {"discrl.training.b": {"g"}}, "discrl.training.b": {"discrl.math.a": {"_f"}}}
    assert find_cycle({k: set(v) for k, v in graph.items()}) == ["discrl.math.a", "discrl.training.b", "discrl.math.a"]
    assert LAYER[folder_of("discrl.training.b")] > LAYER[folder_of("discrl.math.a")]  # a's import goes upward
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None  # shared, not circular


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_and_functions_are_short(path: Path) -> None:
    text = path.read_text()
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{path.name}: {len(text.splitlines())} lines"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            assert length <= MAX_FUNCTION_LINES, f"{path.name}: {node.name} is {length} lines"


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


def test_the_readme_layout_names_every_folder_and_architecture_md_every_module() -> None:
    root = PACKAGE.parents[1]
    readme = (root / "README.md").read_text()
    layout = readme[readme.index("## Layout") :]
    layout = layout[: layout.index("\n## ", 4)]
    assert "docs/architecture.md" in layout
    missing = [f"{folder}/" for folder in sorted(set(LAYER) - {"version"}) if f"{folder}/" not in layout]
    assert not missing, f"README's Layout section does not name {missing}"
    architecture = (root / "docs" / "architecture.md").read_text()
    unnamed = [str(p.relative_to(PACKAGE)) for p in MODULES if p.name != "__init__.py"
               and f"`{p.stem}`" not in architecture and str(p.relative_to(PACKAGE)) not in architecture]
    assert not unnamed, f"docs/architecture.md does not name {unnamed}"


def test_the_command_line_the_report_and_the_background_evaluator_load_without_torch() -> None:
    """``discrl --help``, ``table``, ``plot`` and ``report`` answer without the second that torch takes to import,
    and the background evaluator's process (``training.background``) starts without it."""
    import subprocess
    import sys

    code = ("import sys, discrl.cli, discrl.analysis.report, discrl.analysis.plotting, discrl.sweeps.status, "
            "discrl.cli.main, discrl.training.background; "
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
