"""Many runs of one scenario at once: ``cnpc batch``, a Monte Carlo study of the closed loop.

N runs of one scenario, each with its own draw of the keys that ``--vary KEY=SPEC`` names
(`cnpc.batch.draws.Vary`):

* **the plant**: ``robot.mass``, ``robot.inertia``, ``robot.wheel_base``, ``robot.wheel_radius``,
  ``robot.max_speed`` and ``simulation.disturbance.amplitude`` / ``.frequency`` (`PLANT_KEYS`) are drawn
  for the simulated robot only; the controller keeps the scenario's values as its model, so a draw is a
  mismatch of the plant against the model (the identifier too was trained on the scenario's robot);
* **the start**: ``simulation.initial_pose``;
* **any other key** (``controller.horizon``, ``simulation.seed``, a weight …) changes the whole scenario,
  controller included.

Runs that share the controller's side (the scenario with only the draws of other keys applied) form a
group: one controller, one identifier, one re-planned reference and one compiled program.  A group whose
controller has a compiled step (`cnpc.control.base.Compiled`: the three predictive methodologies and
Kanayama) runs through ``jax.vmap`` of the compiled loop's scan (`cnpc.simulate.chunk_scan`), `LANES`
runs at a time, with the plants' numbers (`cnpc.robot.PlantParams`) and the controllers' initial states
as the batched arguments; any other (the NMPC peer's CasADi step) runs its runs one by one in a process
pool.  With ``ray`` the chunks and the single runs are Ray tasks instead (`cnpc.cluster`).  Every run
keeps its own controller state, so on-line learning learns per run.

A run whose draw is out of its key's bounds is a row ``refused`` with the one-line error; a run whose
torques are not finite is ``failed``; one whose position error after 10 s exceeds `DIVERGED` m is
``diverged``.  The batch goes on past each.

Modules: `draws` (the specs and the draws), `runner` (the groups, the vmapped chunks, the pool),
`report` (the rows, ``summary.md``, the folder).
"""

from cnpc.batch.draws import MAX_RUNS, PLANT_KEYS, POSE_KEY, Vary, draws
from cnpc.batch.report import flat, save_batch, summary
from cnpc.batch.runner import DIVERGED, LANES, Outcome, run_batch

__all__ = [
    "DIVERGED",
    "LANES",
    "MAX_RUNS",
    "PLANT_KEYS",
    "POSE_KEY",
    "Outcome",
    "Vary",
    "draws",
    "flat",
    "run_batch",
    "save_batch",
    "summary",
]
