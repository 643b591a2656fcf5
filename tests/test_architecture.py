"""The house: imports run one way, from the application down to the maths (docs/architecture.md).

Every import of a cnpc module by another, at module level, inside a function or
under TYPE_CHECKING, is read from the source and checked against the layers.
A module may import its own layer and the layers below it; the one exception is
the record's convenience methods (``RunResult.metrics``, ``.plot()``,
``.to_csv()``, ``.save()``), which hand the record to the metrics, plots and
output modules that read it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parents[1] / "src" / "cnpc"

LAYERS = [
    {"errors", "settings", "_jax", "pending", "programs", "cluster"},
    {"geometry", "robot", "trajectory", "nn"},
    {"control", "identify", "cognition"},
    {"record", "simulate", "metrics"},
    {"folders", "plots", "output", "hardware", "tables", "columns"},
    {"scenario"},
    {"pipeline", "experiments", "reproduce", "batch"},
    {"cli", "__init__", "__main__"},
]
ALLOWED_UPWARD = {("record", "plots"), ("record", "output")}
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    return {".".join(p.relative_to(PACKAGE).with_suffix("").parts): p for p in PACKAGE.rglob("*.py")}


def _room(module: str) -> str:
    """The layer entry a module belongs to: its first component (``control.kanayama`` → ``control``)."""
    return module.split(".")[0]


def _layer(module: str) -> int:
    room = _room(module)
    return next(i for i, rooms in enumerate(LAYERS) if room in rooms)


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cnpc."):
            found.add(node.module.removeprefix("cnpc."))
        elif isinstance(node, ast.Import):
            found.update(a.name.removeprefix("cnpc.") for a in node.names if a.name.startswith("cnpc."))
    return found


def test_every_module_has_a_layer():
    for module in _modules():
        if module.endswith("__init__") and module != "__init__":
            module = module.removesuffix(".__init__")
        assert any(_room(module) in rooms for rooms in LAYERS), f"{module} has no layer in docs/architecture.md"


@pytest.mark.parametrize("module", sorted(_modules()))
def test_imports_run_one_way(module):
    if module == "__init__" or module == "__main__":
        return
    mine = _layer(module)
    for target in _imports(_modules()[module]):
        upward = _layer(target) > mine
        if upward and (_room(module), _room(target)) not in ALLOWED_UPWARD:
            pytest.fail(f"cnpc.{module} (layer {mine}) imports cnpc.{target} (layer {_layer(target)})")


def test_the_named_arrows_are_gone():
    modules = _modules()
    assert not _imports(modules["control.base"]) & {"control.kanayama", "control.registry"}
    assert not _imports(modules["simulate"]) & {"plots", "output", "scenario", "folders"}
    importers = [m for m, p in modules.items() if "scenario" in _imports(p)]
    above = {"__init__", "cli", "pipeline", "experiments"}
    assert "pipeline" in importers and {m for m in importers if _room(m) != "batch"} <= above
    assert "simulate" not in _imports(modules["hardware.boebot"])


def test_no_module_is_too_long():
    long = {m: n for m, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
