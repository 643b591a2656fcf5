"""The trained identifier: its model, the robot it was trained for, its file, its start.

A file is one ``.npz`` holding the weights, α, β, the normalisation and a JSON
header (file version, form, Ts, the robot's parameters, the training's
figures).  Loading validates the header with the same strict settings models
as a scenario and checks every array's shape and finiteness, so a damaged or
foreign file is refused with one line naming the file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError

from cnpc._jax import float64, jax, jit, jnp, on_device
from cnpc.errors import CnpcError
from cnpc.identify.patterns import Patterns, features
from cnpc.identify.settings import IdentifierSettings
from cnpc.nn import posture, prng
from cnpc.nn.elman import ElmanParams, ElmanState, init_params, zero_state
from cnpc.pending import write_whole
from cnpc.robot import RobotParams
from cnpc.settings import Settings, first_problem, shape_problem

FILE_VERSION = 1


def save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    """``np.savez`` to ``path``, written whole beside it and then moved into place (never half a file)."""
    return write_whole(path, lambda fh: np.savez(fh, **arrays))


class IdentifierError(CnpcError, ValueError):
    """An identifier file is corrupt, or was trained for another robot or settings."""


class _Header(Settings):
    """The JSON header of an identifier file, validated as strictly as a scenario."""

    version: Literal[1]
    form: Literal["body", "thesis"]
    sample_time: float = Field(ge=1e-3, le=10)
    robot: RobotParams
    meta: dict[str, Any]


@dataclass(frozen=True)
class Identifier:
    """A trained posture identifier: the model, what it was trained for, how well it does.

    Attributes
    ----------
    form : cnpc.nn.posture.Form
    model : PostureModel
        Weights, α, β and normalisation (plain arrays).
    sample_time : float
        Ts, s.
    robot : RobotParams
        The robot it was trained on; `check_robot` refuses another.
    meta : dict
        Seed, settings, training and test figures (JSON-ready).
    """

    form: posture.Form
    model: posture.PostureModel
    sample_time: float
    robot: RobotParams
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def hidden(self) -> int:
        """Hidden units."""
        return int(self.model.alpha.shape[0])

    @float64
    def initial_state(self) -> ElmanState:
        """The recurrent state before the first sample."""
        return zero_state(self.hidden)

    def check_robot(self, robot: RobotParams, sample_time: float | None = None) -> None:
        """Refuse a robot (or sample time) other than the one this identifier was trained for."""
        mine, theirs = self.robot.model_dump(), robot.model_dump()
        changed = [k for k in mine if mine[k] != theirs[k] and k != "limit_wheel_speed"]
        if changed:
            diffs = ", ".join(f"{k} {mine[k]} (trained) vs {theirs[k]}" for k in changed)
            raise IdentifierError(f"identifier was trained for another robot: {diffs}")
        if sample_time is not None and sample_time != self.sample_time:
            raise IdentifierError(f"identifier was trained for Ts = {self.sample_time} s, not {sample_time} s")

    @float64
    def predict(
        self, state: ElmanState, q_prev: np.ndarray, q: np.ndarray, tau_prev: np.ndarray, taus: np.ndarray
    ) -> tuple[np.ndarray, ElmanState]:
        """Parallel-mode prediction of ``len(taus)`` poses (see `cnpc.nn.posture.rollout`)."""
        poses, state = rollout_jit(self.form, self.sample_time, self.model, state, q_prev, q, tau_prev, taus)
        return np.asarray(poses), state

    # persistence --------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the identifier to one ``.npz`` file (written whole, then moved into place)."""
        target = Path(path)
        arrays = {f"params_{k}": np.asarray(v) for k, v in self.model.params._asdict().items()}
        arrays.update({k: np.asarray(v) for k, v in self.model._asdict().items() if k != "params"})
        header = {
            "version": FILE_VERSION,
            "form": self.form.name,
            "sample_time": self.sample_time,
            "robot": self.robot.model_dump(),
            "meta": self.meta,
        }
        return save_npz(target, header=np.array(json.dumps(header, allow_nan=False)), **arrays)

    @classmethod
    @float64
    def load(cls, path: str | Path, robot: RobotParams | None = None, sample_time: float | None = None) -> Identifier:
        """Read an identifier file; refuse a corrupt one, or one trained for another robot.

        Raises
        ------
        IdentifierError
            With a one-line message naming the file and the problem.
        """
        p = Path(path)
        if not p.is_file():
            raise IdentifierError(f"{p}: no such identifier file")
        try:
            with np.load(p, allow_pickle=False) as f:
                text = str(f["header"])
                params = ElmanParams(*(jnp.asarray(f[f"params_{k}"], dtype=jnp.float64) for k in ElmanParams._fields))
                rest = {k: jnp.asarray(f[k], dtype=jnp.float64) for k in posture.PostureModel._fields if k != "params"}
            raw = json.loads(text)
        except RecursionError:
            raise IdentifierError(f"{p}: not a cnpc identifier file (its header nests too deeply)") from None
        except Exception as exc:  # OSError, ValueError, KeyError, zipfile.BadZipFile, TypeError on odd dtypes
            raise IdentifierError(f"{p}: not a cnpc identifier file ({type(exc).__name__})") from None
        problem = shape_problem(raw, 16, 100_000)
        if problem is not None:
            raise IdentifierError(f"{p}: bad identifier header: {problem}")
        if isinstance(raw, dict) and raw.get("version") != FILE_VERSION:
            raise IdentifierError(f"{p}: unsupported identifier file (version {str(raw.get('version'))[:40]})")
        try:
            header = _Header.model_validate(raw)
        except ValidationError as exc:
            raise IdentifierError(f"{p}: bad identifier header: {first_problem(exc)}") from None
        form = posture.FORMS[header.form]
        model = posture.PostureModel(params, **rest)
        _check_shapes(p, form, model)
        ident = cls(form, model, header.sample_time, header.robot, header.meta)
        if robot is not None:
            ident.check_robot(robot, sample_time)
        return ident


def _check_shapes(path: Path, form: posture.Form, model: posture.PostureModel) -> None:
    nh, ni = model.params.VH.shape if model.params.VH.ndim == 2 else (-1, -1)
    expected = {
        "VC": (nh, nh),
        "Vb": (nh,),
        "W": (3, nh),
        "Wb": (3,),
    }
    ok = ni == form.n_inputs and all(getattr(model.params, k).shape == s for k, s in expected.items())
    ok = ok and model.alpha.shape == (nh,) and model.beta.shape == (nh,) and model.in_std.shape == (ni,)
    ok = ok and model.out_std.shape == (3,) and model.in_mean.shape == (ni,) and model.out_mean.shape == (3,)
    leaves = jax.tree.leaves(model)
    # NumPy, not jnp: each eager jnp reduction compiles a kernel, 0.45 s of every run's start
    if not ok or not all(np.isfinite(np.asarray(a)).all() for a in leaves):
        raise IdentifierError(f"{path}: corrupt identifier file (inconsistent shapes or non-finite weights)")
    if not (np.all(np.asarray(model.in_std) > 0) and np.all(np.asarray(model.out_std) > 0)):
        raise IdentifierError(f"{path}: corrupt identifier file (a normalisation spread is not positive)")


@partial(jit, static_argnums=(0, 1))
def rollout_jit(form, ts, model, state, q_prev, q, tau_prev, taus) -> tuple[jnp.ndarray, ElmanState]:
    """`cnpc.nn.posture.rollout`, jit-compiled once per form and Ts."""
    return posture.rollout(form, ts, model, state, q_prev, q, tau_prev, taus)


def _normalisation(form: posture.Form, patterns: Patterns, ts: float) -> tuple[np.ndarray, ...]:
    inputs, targets = features(form, ts, patterns.device_arrays())

    def stats(x):
        x = np.asarray(x)
        std = x.std(axis=0)
        return x.mean(axis=0), np.where(std > 1e-9, std, 1.0)

    return (*stats(inputs), *stats(targets))


@float64
def initial_model(
    settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int, draw: int = 0
) -> posture.PostureModel:
    """Random weights (draw number ``draw``), α and β from ``seed``, and the training data's normalisation."""
    form = settings.posture_form
    key_w, key_a, key_b = prng.split(prng.key(seed), 3)  # jax.random's keys, in NumPy (`cnpc.nn.prng`)
    key_w = prng.fold_in(key_w, draw)
    nh = settings.hidden
    params = init_params(key_w, form.n_inputs, nh, posture.N_OUTPUTS)

    def gains(value, key):
        if value is not None:
            return jnp.full(nh, value)
        return on_device(prng.uniform(key, (nh,), 0.05, 0.95))

    in_mean, in_std, out_mean, out_std = _normalisation(form, patterns, ts)
    return posture.PostureModel(
        params, gains(settings.alpha, key_a), gains(settings.beta, key_b),
        on_device(in_mean), on_device(in_std), on_device(out_mean), on_device(out_std),
    )  # fmt: skip
