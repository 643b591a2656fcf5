"""The cognitive layer (chapter 6): the neural obstacle model, detection, and re-planning round obstacles.

``obstacle``   the obstacle network (6.1–6.4) and the growth by the robot's size (Fig. 6.4)
``detect``     start point, end point, φ and side (§6.2.1.1, Figs. 6.5–6.6)
``spline``     the constrained cubic spline of Appendix H (6.5)
``pso``        particle swarm re-planning (6.9–6.16), vectorised over particles
``shortest``   the exact shortest clearing path (visibility graph), a method and the yardstick
``planner``    `plan`: all of it over a reference, with the timing of (6.6–6.8, 6.16)
"""

from cnpc.cognition.obstacle import ObstacleModel, grow
from cnpc.cognition.planner import Detour, PlannerSettings, PlanResult, plan
from cnpc.cognition.shortest import PlanningError, path_length, shortest_path

__all__ = [
    "Detour",
    "ObstacleModel",
    "PlanResult",
    "PlannerSettings",
    "PlanningError",
    "grow",
    "path_length",
    "plan",
    "shortest_path",
]
