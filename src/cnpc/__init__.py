"""cnpc: cognitive neural predictive control of differential-drive robots.

An implementation of Al-Araji's thesis *Design of a Cognitive Neural Predictive
Controller for Mobile Robot* (Brunel University).  The public API:

>>> import cnpc
>>> result = cnpc.run(cnpc.load_scenario({"simulation": {"samples": 10}}))
>>> sorted(result.metrics["mse"])
['theta', 'x', 'y']
"""

from cnpc.errors import CnpcError, OutputError, PlantError, ScenarioError, TrajectoryError
from cnpc.geometry import Obstacle
from cnpc.pipeline import build_plant, export_boebot, run
from cnpc.record import RunResult
from cnpc.robot import Disturbance, Plant, RobotParams
from cnpc.scenario import Scenario, dump_scenario, load_scenario
from cnpc.simulate import simulate
from cnpc.trajectory import Reference, circle, lemniscate, square, waypoints

__version__ = "0.1.0"

__all__ = [
    "CnpcError",
    "Disturbance",
    "Obstacle",
    "OutputError",
    "Plant",
    "PlantError",
    "Reference",
    "RobotParams",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "TrajectoryError",
    "build_plant",
    "circle",
    "dump_scenario",
    "export_boebot",
    "lemniscate",
    "load_scenario",
    "run",
    "simulate",
    "square",
    "waypoints",
]
