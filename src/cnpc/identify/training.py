"""Off-line training: excite the plant, run both stages, validate on a fresh excitation.

Learning is in two stages, series-parallel then parallel: by back-propagation
with one weight update per pattern, as in Appendix D (`cnpc.identify.series`,
`cnpc.identify.parallel`; each stage runs until its MSE (4.10) falls below a
bound or an epoch limit), or full-batch by Levenberg–Marquardt
(`cnpc.identify.batch`).  The learning curves are recorded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cnpc._jax import float64, jax
from cnpc.identify.batch import train_parallel_lm, train_series_lm
from cnpc.identify.model import Identifier, IdentifierError
from cnpc.identify.parallel import train_parallel
from cnpc.identify.patterns import Patterns
from cnpc.identify.series import Progress, train_series
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.validate import envelope, evaluate
from cnpc.nn.excitation import excite
from cnpc.robot import Plant
from cnpc.settings import non_finite_key

DIVERGED_MSE = 1e6
"""m² + rad²: an identifier whose MSE exceeds this (errors of a kilometre) has diverged."""
THESIS_MSE = {"series_parallel": 4.5e-4, "series_parallel_epochs": 2230, "parallel": 6.9e-6, "parallel_epochs": 3766}


@dataclass(frozen=True)
class TrainingReport:
    """Learning curves (MSE (4.10) per epoch) and figures of one training.

    ``wall_s`` is the only figure that depends on the machine; `summary` keeps
    it in its own ``timing`` block so that everything else can be compared
    exactly between runs.
    """

    series_curve: np.ndarray
    parallel_curve: np.ndarray
    train: dict[str, Any]
    test: dict[str, Any]
    wall_s: float

    def summary(self) -> dict[str, Any]:
        """The ``identify.json`` content."""
        return {
            "series_parallel": {"epochs": int(self.series_curve.size), "mse": _last(self.series_curve)},
            "parallel": {"epochs": int(self.parallel_curve.size), "mse": _last(self.parallel_curve)},
            "train": self.train,
            "test": self.test,
            "thesis": THESIS_MSE,
            "timing": {"wall_s": self.wall_s},
        }


def _last(curve: np.ndarray) -> float | None:
    """The last finite value of a learning curve (a non-finite epoch of the parallel stage was undone)."""
    finite = curve[np.isfinite(curve)]
    return float(finite[-1]) if finite.size else None


@float64
def train(
    plant: Plant,
    settings: IdentifierSettings,
    seed: int,
    progress: Progress | None = None,
) -> tuple[Identifier, TrainingReport, dict[str, Patterns]]:
    """Excite the plant, train both stages, validate on a fresh excitation; retrain past the gate.

    Parameters
    ----------
    plant : Plant
        The robot to identify (its disturbance is part of the data).
    settings : IdentifierSettings
    seed : int
        Used when ``settings.seed`` is None.
    progress : callable, optional
        ``progress(stage, epoch, epochs, mse)`` after each epoch.

    Returns
    -------
    identifier, report, data
        ``data`` holds the ``"train"`` and ``"test"`` patterns.  The
        identifier's ``meta`` records the seed used, the trainings tried
        (``attempts``) and the data's ``envelope`` (`cnpc.identify.validate.envelope`).

    Raises
    ------
    IdentifierError
        If training diverged (non-finite weights or figures): lower the learning rates.
    """
    start = time.perf_counter()
    first = settings.seed if settings.seed is not None else seed
    best, attempts = None, []
    for attempt in range(settings.retrains + 1):
        used = (first + 1000 * attempt) % (2**31 - 1)
        result = _train_once(plant, settings, used, progress)
        mse = result[1]["mse_one_step"]
        attempts.append({"seed": used, "test_mse_one_step": mse})
        if best is None or mse < best[1]["mse_one_step"]:
            best = result
        if settings.gate is None or mse <= settings.gate:
            break
    model, report_test, report_train, curves, data, used_seed, draw = best
    wall = time.perf_counter() - start
    report = TrainingReport(curves[0], curves[1], report_train, report_test, wall)
    meta = {
        "seed": used_seed,
        "weight_draw": draw,
        "attempts": attempts,
        "envelope": envelope(data["train"], plant.sample_time),
        "settings": settings.model_dump(mode="json"),
        **report.summary(),
    }
    ident = Identifier(settings.posture_form, model, plant.sample_time, plant.robot, meta)
    return ident, report, data


def _train_once(plant: Plant, settings: IdentifierSettings, seed: int, progress: Progress | None) -> tuple:
    """One training from ``seed``: (model, test figures, train figures, curves, data, seed, draw)."""
    form, ts = settings.posture_form, plant.sample_time
    train_data = Patterns.from_excitation(excite(plant, settings.train_samples, settings.excitation, seed))
    test_data = Patterns.from_excitation(excite(plant, settings.test_samples, settings.excitation, seed + 1))
    series, parallel = (
        (train_series_lm, train_parallel_lm) if settings.training == "lm" else (train_series, train_parallel)
    )
    model, draw, series_curve = series(settings, train_data, ts, seed, progress)
    if series_curve.size and not series_curve[-1] < DIVERGED_MSE:
        raise IdentifierError(
            f"identifier training diverged (series-parallel MSE {series_curve[-1]}) at learning rate "
            f"{settings.rate:g}: lower it"
        )
    model, parallel_curve = parallel(settings, model, train_data, ts, progress)
    if not all(np.isfinite(np.asarray(a)).all() for a in jax.tree.leaves(model)):
        raise IdentifierError(
            f"identifier training diverged (non-finite weights) at learning rate {settings.rate:g}: lower it"
        )
    report_train = evaluate(form, ts, model, train_data, settings.window)
    report_test = evaluate(form, ts, model, test_data, settings.window)
    overflowed = non_finite_key({"train": report_train, "test": report_test}) is not None
    if overflowed or not report_train["mse_one_step"] < DIVERGED_MSE:
        raise IdentifierError("identifier training diverged (its predictions overflow): lower the learning rates")
    data = {"train": train_data, "test": test_data}
    return model, report_test, report_train, (series_curve, parallel_curve), data, seed, draw
