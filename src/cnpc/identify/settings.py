"""The identifier's settings (``[identifier]`` of a scenario), owned here beside the code that reads them."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from cnpc.nn import posture
from cnpc.nn.excitation import ExcitationSettings
from cnpc.settings import Settings

MAX_HIDDEN = 64
MAX_EPOCHS = 100_000
MAX_SAMPLES = 100_000
MAX_WINDOW = 100


class LmSettings(Settings):
    """The full-batch Levenberg–Marquardt stages (``[identifier.lm]``, `cnpc.identify.batch`).

    Attributes
    ----------
    restart_iterations : int
        Iterations on each of ``restarts`` weight draws before the best is kept (3).
    series_iterations, parallel_iterations : int
        Each stage's limit of accepted steps (30 and 15).
    tolerance : float
        A stage stops when a step lowers its cost by less than this fraction (1e-6).
    jacobian_stride : int
        The Jacobian is taken on every this-many-th pattern or window (5), the cost on all.
    """

    restart_iterations: int = Field(3, ge=1, le=1000)
    series_iterations: int = Field(30, ge=0, le=1000)
    parallel_iterations: int = Field(15, ge=0, le=1000)
    tolerance: float = Field(1e-6, ge=0, lt=1)
    jacobian_stride: int = Field(5, ge=1, le=1000)


class IdentifierSettings(Settings):
    """How the posture identifier is built and trained (``[identifier]``).

    Attributes
    ----------
    form : {"body", "thesis"}
        See `cnpc.nn.posture`; `posture_form` is the form object itself.
    hidden : int
        Hidden (and context) units (8; the thesis's 5-6-6-3 has 6), at most 64.
        With 6000 training samples, 8 units halve the test one-step MSE of 6
        (1.3–2.1·10⁻⁵ against 3–5·10⁻⁵ over seeds 0–9); 10 trained twice as
        long and predicted worse.
    alpha, beta : float, optional
        Context gains of (4.3), the same for every unit; by default each unit
        draws its own from the seed, uniform in (0, 1).
    learning_rate : float, optional
        Series-parallel rate; default 0.1 (the thesis's) for the thesis form,
        0.05 for the body form.  At most 10: beyond it every update diverges.
    training : {"patterns", "lm"}
        ``"patterns"``: Appendix D's rule, one back-propagation update per
        pattern, epoch after epoch (`cnpc.identify.series`,
        `cnpc.identify.parallel`; the rate, momentum, decay and epoch keys
        are its).  ``"lm"``: the same two losses fitted full-batch by
        Levenberg–Marquardt (`cnpc.identify.batch`, ``[identifier.lm]``).
    lm : LmSettings
    momentum : float
        Momentum of the updates (§4.3.5); 0 is plain Appendix D.
    rate_decay : float
        Each stage's learning rate decays geometrically from its initial value
        to this fraction of it at the stage's last epoch (1: constant, as the
        thesis; 0.03 by default, which removes most of per-pattern SGD's noise).
    restarts, restart_epochs : int
        The series-parallel stage starts from ``restarts`` random weight draws,
        trains each for ``restart_epochs`` and keeps the best (by training
        MSE): per-pattern back-propagation on a recurrent cell is sensitive to
        its initial weights (measured: one draw in four ends 5-10× worse).
    series_epochs, series_mse : int, float
        Series-parallel stage: epoch limit and the MSE (4.10) bound that stops it.
    parallel : {"windows", "thesis", "none"}
        The parallel stage (`cnpc.identify.parallel`).
    parallel_epochs, parallel_mse : int, float
        Its epoch limit and MSE bound (on the parallel stage's own error).
    parallel_learning_rate : float, optional
        Default: ``learning_rate / 25`` (0.002 for the body form): a window's
        gradient sums five steps' sensitivities.
    parallel_batch : int
        Windows per update of ``parallel = "windows"``, their gradients summed
        at the per-window rate (1: Appendix D's one update per pattern), at
        most 1000.  16 by default: the stage's epochs cost a third as much,
        and over seeds 0–9 the predictive loops on it track as on the
        per-pattern rule's identifiers (docs/thesis.md, D18b).
    parallel_stride : int
        Each epoch of ``parallel = "windows"`` trains on every this-many-th
        window, the first one moving on by a sample each epoch, so that
        ``parallel_stride`` epochs see every window once; each window's
        gradient weighs ``parallel_stride``, and an update sums
        ⌈parallel_batch / parallel_stride⌉ of them, so that it spans the
        same samples as before (1: every window, every epoch), at most 100.
        2 by default: the stage's epochs cost about half as much, and over
        seeds 0–9 the identifiers pass the same gates and the predictive
        loops on them track as on every window's (docs/thesis.md, D18c).
    slow_speed : float, optional
        v₀ of the parallel stage's window weights ``1/(1 + (v/v₀)²)``, m/s
        (0.6; None: unweighted), so that slow windows are not drowned by the
        fast ones' larger errors (`cnpc.identify.parallel.window_weights`).
    window : int
        Free-run window of ``parallel = "windows"`` and of the validation,
        samples; at most half the shorter data set.
    train_samples, test_samples : int
        Excitation lengths (6000 and 1000 by default; the thesis used 125), 10 to 100 000.
    gate : float, optional
        Retrain with the next seed (seed + 1000 i) while the test set's
        one-step MSE (4.10) exceeds this, m² + rad² (4e-5; None: never).
        Measured over seeds 0–9 of the default settings, the good trainings
        give 1.3–2.1·10⁻⁵ and the two poor ones 8.0·10⁻⁵ and 1.7·10⁻⁴.
    retrains : int
        At most this many retrainings (2); the best (by test one-step MSE) is kept.
    seed : int, optional
        Seed of the weights, α, β and the training excitation (the test set
        uses seed + 1), 0 to 2³¹ − 2; default: the scenario's ``simulation.seed``.
    excitation : ExcitationSettings
    """

    form: Literal["body", "thesis"] = "body"
    hidden: int = Field(8, ge=1, le=MAX_HIDDEN)
    alpha: float | None = Field(None, ge=1e-6, lt=1)
    beta: float | None = Field(None, ge=1e-6, lt=1)
    learning_rate: float | None = Field(None, ge=1e-9, le=10)
    training: Literal["patterns", "lm"] = "patterns"
    lm: LmSettings = Field(default_factory=LmSettings)
    momentum: float = Field(0.0, ge=0, lt=1)
    rate_decay: float = Field(0.03, ge=1e-6, le=1)
    restarts: int = Field(4, ge=1, le=100)
    restart_epochs: int = Field(60, ge=1, le=MAX_EPOCHS)
    series_epochs: int = Field(500, ge=1, le=MAX_EPOCHS)
    series_mse: float = Field(0.0, ge=0)
    parallel: Literal["windows", "thesis", "none"] = "windows"
    parallel_epochs: int = Field(500, ge=0, le=MAX_EPOCHS)
    parallel_mse: float = Field(0.0, ge=0)
    parallel_learning_rate: float | None = Field(None, ge=1e-9, le=10)
    parallel_batch: int = Field(16, ge=1, le=1000)
    parallel_stride: int = Field(2, ge=1, le=100)
    slow_speed: float | None = Field(0.6, ge=1e-3, le=100)
    window: int = Field(5, ge=1, le=MAX_WINDOW)
    train_samples: int = Field(6000, ge=10, le=MAX_SAMPLES)
    test_samples: int = Field(1000, ge=10, le=MAX_SAMPLES)
    seed: int | None = Field(None, ge=0, le=2**31 - 2)
    gate: float | None = Field(4e-5, ge=1e-12, le=1e6)
    retrains: int = Field(2, ge=0, le=10)
    excitation: ExcitationSettings = Field(default_factory=ExcitationSettings)

    @model_validator(mode="after")
    def _window_fits(self) -> IdentifierSettings:
        shortest = min(self.train_samples, self.test_samples)
        if self.window > shortest // 2:
            raise ValueError(
                f"window ({self.window} samples) must be at most half the shorter data set "
                f"({shortest} samples): raise train_samples and test_samples or shorten the window"
            )
        return self

    @model_validator(mode="after")
    def _stride_fits(self) -> IdentifierSettings:
        windows = self.train_samples - self.window + 1
        if self.parallel_stride > windows:
            raise ValueError(
                f"parallel_stride ({self.parallel_stride}) must be at most the training set's free-run windows "
                f"({windows} = train_samples - window + 1), or an epoch would train on none"
            )
        return self

    @property
    def posture_form(self) -> posture.Form:
        """The form object named by ``form``."""
        return posture.FORMS[self.form]

    @property
    def rate(self) -> float:
        """The series-parallel learning rate in force."""
        if self.learning_rate is not None:
            return self.learning_rate
        return 0.1 if self.form == "thesis" else 0.05

    @property
    def parallel_rate(self) -> float:
        """The parallel-stage learning rate in force."""
        return self.parallel_learning_rate if self.parallel_learning_rate is not None else self.rate / 25
