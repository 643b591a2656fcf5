"""The controller kinds: name → (settings model, controller class).

A new methodology registers here, with its settings model beside its code;
`cnpc.scenario` builds the ``[controller]`` table's schema from this list, so
a kind registered here is a kind a scenario file can name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Union

from pydantic import Field

from cnpc.control.adaptive import InverseDynamicsSettings, NeuralSettings, PidSettings, PredictiveController
from cnpc.control.base import Controller
from cnpc.control.kanayama import KanayamaController, KanayamaSettings
from cnpc.control.nmpc import NmpcController, NmpcSettings
from cnpc.identify.model import Identifier
from cnpc.robot import Disturbance, RobotParams
from cnpc.settings import Settings


@dataclass(frozen=True)
class Kind:
    """One registered controller: its settings model and the class it builds."""

    settings: type[Settings]
    controller: type


KINDS: dict[str, Kind] = {
    "kanayama": Kind(KanayamaSettings, KanayamaController),
    "nmpc": Kind(NmpcSettings, NmpcController),
    "neural": Kind(NeuralSettings, PredictiveController),
    "pid": Kind(PidSettings, PredictiveController),
    "inverse-dynamics": Kind(InverseDynamicsSettings, PredictiveController),
}

ControllerSettings = Annotated[Union[tuple(kind.settings for kind in KINDS.values())], Field(discriminator="kind")]
"""The ``[controller]`` table: one of the registered kinds' settings, chosen by ``kind``."""

DEFAULT_KIND = "neural"


def needs_identifier(settings: Any) -> bool:
    """Whether the controller ``settings`` describe predicts with the learned identifier."""
    cls = KINDS[settings.kind].controller
    return getattr(cls, "needs_identifier", False) and getattr(settings, "predictor", None) == "identifier"


def build_controller(
    settings: Any,
    robot: RobotParams,
    sample_time: float,
    disturbance: Disturbance | None = None,
    identifier: Identifier | None = None,
) -> Controller:
    """The controller that ``settings`` (one registered kind's settings model) describes.

    ``disturbance`` is the plant's, handed only to a controller class that
    declares ``needs_disturbance`` (the NMPC peer, for ``model_disturbance``);
    ``identifier`` only to one that declares ``needs_identifier`` (the
    predictive methodologies of chapter 5).
    """
    cls = KINDS[settings.kind].controller
    if getattr(cls, "needs_disturbance", False):
        return cls(settings, robot, sample_time, disturbance)
    if getattr(cls, "needs_identifier", False):
        if identifier is None and needs_identifier(settings):
            raise ValueError(f"controller {settings.kind!r} predicts with the identifier: pass one")
        return cls(settings, robot, sample_time, identifier)
    return cls(settings, robot, sample_time)
