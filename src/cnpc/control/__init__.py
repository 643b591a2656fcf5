"""Controllers: one object per methodology, all behind the contract of `cnpc.control.base`.

``base``       the contract (`Controller`) and what every methodology shares
``registry``   the kinds a scenario can name, each with its settings model
``kanayama``   Kanayama's law + inverse dynamics, the classical comparator
``nmpc``       exact-model nonlinear MPC with CasADi and IPOPT, the peer
"""

from cnpc.control.base import Controller, robot_frame_error
from cnpc.control.kanayama import KanayamaController, KanayamaSettings
from cnpc.control.nmpc import NmpcController, NmpcSettings
from cnpc.control.registry import KINDS, ControllerSettings, build_controller

__all__ = [
    "KINDS",
    "Controller",
    "ControllerSettings",
    "KanayamaController",
    "KanayamaSettings",
    "NmpcController",
    "NmpcSettings",
    "build_controller",
    "robot_frame_error",
]
