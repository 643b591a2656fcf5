"""Results folders: written whole or not at all, and read back.

A results folder holds ``metrics.json``, ``trajectory.csv``, ``scenario.toml``
(the fully resolved scenario, to repeat the run exactly) and ``plots/*.png``.
It is written into a temporary folder beside the target and moved into place
only when complete, so a failure leaves nothing half-written and an earlier
result in the same place is only replaced by a complete new one.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cnpc.errors import OutputError

if TYPE_CHECKING:
    from cnpc.identify import Identifier, Patterns, TrainingReport
    from cnpc.scenario import Scenario
    from cnpc.simulate import RunResult

MARKER = "metrics.json"
MARKERS = (MARKER, "identify.json")  # a run's folder, an identifier's folder


def is_results_folder(path: Path) -> bool:
    """True for a folder that cnpc wrote (it holds ``metrics.json`` or ``identify.json``)."""
    return path.is_dir() and any((path / marker).is_file() for marker in MARKERS)


def check_target(target: Path) -> None:
    """Refuse a target that exists and is not a results folder cnpc wrote (never overwrite it)."""
    if target.exists() and not is_results_folder(target):
        raise OutputError(f"{target}: exists and is not a cnpc results folder; choose another --out")


def write_atomically(directory: str | Path, fill: Callable[[Path], None]) -> Path:
    """Create ``directory`` by calling ``fill(tmp)`` on a temporary folder, then moving it into place.

    An existing ``directory`` is replaced only if cnpc wrote it (it holds one
    of `MARKERS`); any other existing path is refused, never overwritten.

    Raises
    ------
    OutputError
        If the target is an existing folder or file that cnpc did not write,
        or cannot be created.
    """
    target = Path(directory)
    check_target(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        tmp.chmod(0o755)  # mkdtemp makes it private; a results folder is an ordinary folder
    except OSError as exc:
        raise OutputError(f"{target}: cannot create the results folder ({exc.strerror or exc})") from None
    try:
        fill(tmp)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            target.rename(old / target.name)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def save_run(result: RunResult, directory: str | Path, *, replace: bool = True) -> Path:
    """Write a run's metrics, trajectory, resolved scenario and plots to ``directory``.

    Parameters
    ----------
    result : RunResult
    directory : path
        The results folder to create (or replace, if cnpc wrote it and
        ``replace`` is true).
    replace : bool
        Refuse an existing results folder when false.

    Returns
    -------
    pathlib.Path
        The folder written.
    """
    from cnpc.scenario import dump_scenario

    target = Path(directory)
    if not replace and target.exists():
        raise OutputError(f"{target}: already exists")

    def fill(tmp: Path) -> None:
        (tmp / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
        result.to_csv(tmp / "trajectory.csv")
        if result.scenario is not None:
            (tmp / "scenario.toml").write_text(dump_scenario(result.scenario))
        result.plot(tmp / "plots")

    return write_atomically(target, fill)


def load_metrics(directory: str | Path) -> dict[str, Any]:
    """The metrics of a results folder, or `OutputError` naming what is wrong."""
    path = Path(directory) / MARKER
    if not Path(directory).is_dir():
        raise OutputError(f"{directory}: no such results folder")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise OutputError(f"{directory}: not a cnpc results folder (no {MARKER})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OutputError(f"{path}: cannot be read ({exc})") from None
    if not isinstance(data, dict) or "mse" not in data:
        raise OutputError(f"{path}: not a cnpc metrics file")
    return data


def save_identification(
    ident: Identifier,
    report: TrainingReport,
    data: dict[str, Patterns],
    directory: str | Path,
    scenario: Scenario | None = None,
) -> Path:
    """Write ``identifier.npz``, ``identify.json``, the resolved scenario and the plots of a training."""
    from cnpc.identify import predictions
    from cnpc.plots import plot_identifier, plot_learning_curves
    from cnpc.scenario import dump_scenario

    window = int(report.test["window"])

    def fill(tmp: Path) -> None:
        ident.save(tmp / "identifier.npz")
        (tmp / "identify.json").write_text(json.dumps(report.summary(), indent=2) + "\n")
        if scenario is not None:
            (tmp / "scenario.toml").write_text(dump_scenario(scenario))
        plots = tmp / "plots"
        plots.mkdir()
        plot_learning_curves(report).figure.savefig(plots / "learning_curves.png", dpi=110)
        for name, patterns in data.items():
            one_step, windows, _ = predictions(ident.form, ident.sample_time, ident.model, patterns, window)
            shown = slice(0, min(200, patterns.q.shape[0]))
            fig = plot_identifier(
                patterns.q_next[shown], one_step[shown], windows[: shown.stop - window + 1],
                ident.sample_time, f"identifier ({ident.form} form) against the plant: {name} set",
            )  # fmt: skip
            fig.savefig(plots / f"identifier_{name}.png", dpi=110)

    return write_atomically(directory, fill)
