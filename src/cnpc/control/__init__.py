"""Controllers: one object per methodology, all behind the contract of `cnpc.control.base`."""

from cnpc.control.base import Controller, build_controller, robot_frame_error
from cnpc.control.kanayama import KanayamaController, inverse_dynamics

__all__ = ["Controller", "KanayamaController", "build_controller", "inverse_dynamics", "robot_frame_error"]
