"""Appendix G: choose the number of hidden nodes by starting large and removing nodes while it over-learns."""

from __future__ import annotations

from dataclasses import dataclass

from cnpc._jax import float64
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.training import train
from cnpc.robot import Plant


@dataclass(frozen=True)
class SizeSelection:
    """Appendix G's procedure: the sizes tried, their train/test errors, and the size picked."""

    tried: list[dict[str, float]]
    picked: int


@float64
def select_size(
    plant: Plant, settings: IdentifierSettings, seed: int, largest: int | None = None, tolerance: float = 2.0
) -> SizeSelection:
    """Appendix G: start large, remove a hidden node while the network over-learns.

    Over-learning is judged as Appendix G does, by comparing the learning-set
    and test-set errors: the test set's one-step MSE more than ``tolerance``
    times the learning set's.  Starts at ``2 J + 1`` hidden nodes (J inputs)
    and stops at the first size that generalises, or at J (§4.4's minimum).
    """
    n_in = settings.posture_form.n_inputs
    size = largest or 2 * n_in + 1
    tried = []
    while True:
        trial = settings.model_copy(update={"hidden": size})
        _, report, _ = train(plant, trial, seed)
        ratio = report.test["mse_one_step"] / max(report.train["mse_one_step"], 1e-30)
        tried.append({"hidden": size, "train_mse": report.train["mse_one_step"],
                      "test_mse": report.test["mse_one_step"], "ratio": ratio})  # fmt: skip
        if ratio <= tolerance or size <= n_in:
            return SizeSelection(tried, size)
        size -= 1
