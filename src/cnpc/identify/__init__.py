"""The posture identifier (chapter 4): a modified Elman network that learns the robot.

The package's files follow the learner's stages:

``settings``   `IdentifierSettings`, the ``[identifier]`` table of a scenario
``patterns``   the data set (`Patterns`) and the MSE (4.10)
``model``      `Identifier`: the trained model, its robot, its ``.npz`` file
``series``     the series-parallel stage (Fig. 4.5, Appendix D)
``validate``   one-step, N-step window and free-run figures (§4.3.5)
``parallel``   the parallel stage (Fig. 4.6), thesis or windowed
``training``   `train`: excitation, both stages, validation (`TrainingReport`)
``cache``      `load_or_train`, keyed on everything that changes a training
``sizing``     Appendix G's hidden-layer sizing (`select_size`)

The form of the network (``"body"`` or ``"thesis"``, `cnpc.nn.posture.FORMS`)
is one object chosen once from the settings and handed to every stage.  The on-line update in the
loop is the predictor's (`cnpc.control.predictor.IdentifierPredictor.learn`).
"""

from cnpc.identify.cache import cache_key, cache_path, default_cache_dir, load_or_train
from cnpc.identify.model import FILE_VERSION, Identifier, IdentifierError, initial_model
from cnpc.identify.patterns import Patterns, pose_mse
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.sizing import SizeSelection, select_size
from cnpc.identify.training import THESIS_MSE, TrainingReport, train
from cnpc.identify.validate import evaluate, predictions

__all__ = [
    "FILE_VERSION",
    "THESIS_MSE",
    "Identifier",
    "IdentifierError",
    "IdentifierSettings",
    "Patterns",
    "SizeSelection",
    "TrainingReport",
    "cache_key",
    "cache_path",
    "default_cache_dir",
    "evaluate",
    "initial_model",
    "load_or_train",
    "pose_mse",
    "predictions",
    "select_size",
    "train",
]
