"""The layers of docs/architecture.md hold: every runtime import points down.

Imports inside `if TYPE_CHECKING:` are for annotations only and do not count.
"""

import ast
from pathlib import Path

import pytest
from helpers import REPO

PACKAGE = REPO / "sweeploc_cli"
BASE = {"__init__", "errors", "json_reader", "paths", "zip_reader"}  # root, errors, inputs
# What each layer may import at run time, besides BASE and itself.
ALLOWED = {
    "errors": set(),
    "json_reader": set(),
    "paths": set(),
    "zip_reader": set(),
    "geometry": set(),
    "models": {"geometry"},
    "core": {"geometry", "models"},
    "plot": set(),
    "plan_plot": {"plot"},
    "sim": {"geometry", "models", "core"},
    "vision": {"geometry", "models", "core", "sim"},
    "sitebuild": {"geometry", "models", "core", "sim", "vision"},
    "stagekit": {"geometry", "models", "core", "sitebuild", "vision"},
    "baselines": {"geometry", "models", "core", "sitebuild", "vision"},
    "query": {"geometry", "models", "core", "sitebuild"},
    "site_runtime": {"geometry", "models", "core", "sitebuild", "query", "plot"},
    "level_choice": {"models", "core", "site_runtime"},
    "evaluate": {"geometry", "models", "core", "sitebuild", "site_runtime", "level_choice", "plot"},
    "importers": {"geometry", "models", "core"},
    "api": {"models", "core", "sitebuild", "site_runtime", "level_choice", "evaluate"},
    "serve": {"core", "api"},
    "cli": {
        "geometry",
        "models",
        "core",
        "plot",
        "plan_plot",
        "sim",
        "vision",
        "sitebuild",
        "stagekit",
        "query",
        "site_runtime",
        "level_choice",
        "evaluate",
        "api",
        "serve",
        "importers",
    },  # fmt: skip
    "__main__": {"cli"},
    "__init__": {"core"},  # re-exports hookimpl for plugins
}


def runtime_imports(path: Path) -> set[str]:
    """The sweeploc_cli layers a module imports outside `if TYPE_CHECKING:` blocks."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            return
        names = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "sweeploc_cli":
                found.add(parts[1] if len(parts) > 1 else "__init__")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text()))
    return found


def layer_of(path: Path) -> str:
    return path.relative_to(PACKAGE).with_suffix("").parts[0]


MODULES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    layer = layer_of(path)
    assert layer in ALLOWED, f"{layer}: a new layer; add it to docs/architecture.md and here"
    wrong = runtime_imports(path) - ALLOWED[layer] - BASE - {layer}
    assert not wrong, f"{path.relative_to(REPO)} ({layer}) imports {sorted(wrong)}"


def test_core_never_imports_sim_vision_or_cli():
    for path in (PACKAGE / "core").rglob("*.py"):
        assert not runtime_imports(path) & {"sim", "vision", "cli", "api"}, path


def test_imports_are_absolute():
    """Absolute imports only: a module's dependencies read the same wherever it moves."""
    for path in MODULES:
        tree = ast.parse(path.read_text())
        relative = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level]
        assert not relative, f"{path.relative_to(REPO)} uses a relative import"


def test_built_in_plugins_do_not_reach_into_the_cli():
    for path in (REPO / "plugins").glob("*.py"):
        assert not runtime_imports(path) & {"cli", "api", "evaluate"}, path
