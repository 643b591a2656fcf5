"""The controller kinds: name → (settings model, controller class).

A new methodology registers here, with its settings model beside its code;
`cnpc.scenario` builds the ``[controller]`` table's schema from this list, so
a kind registered here is a kind a scenario file can name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Union

from pydantic import Field

from cnpc.control.base import Controller
from cnpc.control.kanayama import KanayamaController, KanayamaSettings
from cnpc.control.nmpc import NmpcController, NmpcSettings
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
}

ControllerSettings = Annotated[Union[tuple(kind.settings for kind in KINDS.values())], Field(discriminator="kind")]
"""The ``[controller]`` table: one of the registered kinds' settings, chosen by ``kind``."""

DEFAULT_KIND = "kanayama"


def build_controller(
    settings: Any, robot: RobotParams, sample_time: float, disturbance: Disturbance | None = None
) -> Controller:
    """The controller that ``settings`` (one registered kind's settings model) describes.

    ``disturbance`` is the plant's, handed only to a controller class that
    declares ``needs_disturbance`` (the NMPC peer, for ``model_disturbance``).
    """
    cls = KINDS[settings.kind].controller
    if getattr(cls, "needs_disturbance", False):
        return cls(settings, robot, sample_time, disturbance)
    return cls(settings, robot, sample_time)
