"""The house: imports run one way, from the application down to the maths (docs/architecture.md).

Every import of a cnpc module by another, at module level, inside a function or
under TYPE_CHECKING, is read from the source and checked against the layers.
A module may import its own layer and the layers below it, and no two modules
import each other (not even under TYPE_CHECKING or inside a function).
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
        if _layer(target) > mine:
            pytest.fail(f"cnpc.{module} (layer {mine}) imports cnpc.{target} (layer {_layer(target)})")


def test_the_named_arrows_are_gone():
    modules = _modules()
    assert not _imports(modules["control.base"]) & {"control.kanayama", "control.registry"}
    assert not _imports(modules["simulate"]) & {"plots", "output", "scenario", "folders"}
    importers = [m for m, p in modules.items() if "scenario" in _imports(p)]
    above = {"__init__", "cli", "pipeline", "experiments"}
    assert "pipeline" in importers and {m for m in importers if _room(m) != "batch"} <= above
    assert "simulate" not in _imports(modules["hardware.boebot"])
    # issue 19, item 5: the record is plain data (its conveniences are `pipeline.RunResult`'s), and the
    # Boe-Bot export is handed its figure's drawing
    assert not _imports(modules["record"]) & {"metrics", "output", "plots"}
    assert "plots" not in _imports(modules["hardware.boebot"])


def test_no_two_modules_import_each_other():
    modules = _modules()
    names = {m.removesuffix(".__init__"): m for m in modules}
    pairs = [
        (a, b)
        for a, path in modules.items()
        for b in _imports(path)
        if b in names and a.removesuffix(".__init__") in _imports(modules[names[b]]) and a < b
    ]
    assert not pairs, f"import circles: {pairs}"


def test_no_module_is_too_long():
    long = {m: n for m, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


FILE_CALLS = {
    "open", "read_text", "write_text", "read_bytes", "write_bytes", "mkdir", "unlink", "rename", "replace_file",
    "load", "save", "savez", "save_npz", "load_or_train", "load_or_train_feedforward", "default_cache_dir",
    "is_file", "exists", "iterdir", "glob", "touch",
}  # fmt: skip


def _called(node: ast.AST) -> set[str]:
    """The names a function calls: ``f(...)``, ``x.f(...)``, ``self.f(...)``."""
    names = set()
    for call in ast.walk(node):
        if isinstance(call, ast.Call):
            func = call.func
            names.add(func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else "")
    return names


@pytest.mark.parametrize("module", sorted(m for m in _modules() if m.startswith("control.")))
def test_reset_reads_and_writes_no_file(module):
    """A controller's ``reset`` returns its state and nothing else (issue 19, item 5): neither it nor the
    functions and methods of its own module that it calls, at any depth, touch a file; the feedforward
    network's cache on disk is the pipeline's preparation (`cnpc.pipeline.prepare_feedforward`)."""
    tree = ast.parse(_modules()[module].read_text())
    local = {n.name: n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}
    for reset in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "reset"):
        seen, todo = set(), [reset]
        while todo:
            fn = todo.pop()
            if fn.name in seen and fn is not reset:
                continue
            seen.add(fn.name)
            calls = _called(fn)
            touched = calls & FILE_CALLS
            assert not touched, f"cnpc.{module}: reset reaches {fn.name}, which calls {sorted(touched)}"
            todo += [local[name] for name in calls if name in local and name not in seen]
