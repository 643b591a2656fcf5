"""JAX for every module of cnpc: 64-bit floats where cnpc computes, and nothing global at import.

The identifier, the predictive optimiser and the plant integrate small
differences of poses over many samples; single precision loses them, so cnpc
computes in double precision (docs/architecture.md, layer 0).  Importing cnpc
changes no setting of JAX: each public entry point that computes with JAX
(`cnpc.run`, `cnpc.simulate`, `cnpc.Plant`'s methods, the identifier's
training and loading, the controllers' ``reset``, ``step`` and ``compiled``,
the batch runner and the workers of ``compare`` and ``sweep``) runs inside
``jax.enable_x64(True)`` (`float64`), which restores the user's setting on
return; JAX's compiled programs are keyed on that setting, so a user's own
single-precision programs are untouched.  Code that calls cnpc's internals
directly (the test suite, the benchmarks) asks for the global setting with
`use_float64`.

JAX's persistent compilation cache is switched on where it is asked for: by
the ``cnpc`` command (`use_compilation_cache`, and in its pool and Ray
workers), or by an API user calling ``cnpc.use_compilation_cache()``.

Modules import ``jax`` and ``jnp`` from here instead of from JAX directly:
stand-ins that import JAX at their first attribute, so that loading and
checking a scenario imports none of it (`_Deferred`).

`maximum`, `minimum` and `clip` are JAX's, differentiated by JAX's own rule
written with selects: XLA's CPU backend does not fuse the division of JAX's
rule into more than one consumer, so inside the predictive step's
forward-mode Jacobian each such division was a kernel of its own
(docs/architecture.md, *Kernels, not flops*).  Values and derivatives are
JAX's own, bit for bit.

`on_device` puts a host value on the device without a program: JAX lifts a NumPy
array or a Python scalar by an eager primitive (``jnp.asarray``, ``jnp.zeros``), a
small program compiled per shape and dtype.

`jit` is ``jax.jit`` with XLA's compile options for cnpc's programs
(`COMPILER_OPTIONS`): on the jaxlib release where it was measured, XLA's CPU
backend emits their kernels by its elemental emitters instead of its fusion
emitters, and the thesis cases' loops compiled in about half the time
(docs/architecture.md, *Compile time*; ``CNPC_FAST_COMPILE=0`` keeps XLA's
defaults).  The options are per program: a user's own programs keep XLA's
defaults.

`OneBuffer` calls a jitted function so that its outputs come back as one
buffer: XLA's CPU client makes each output an array of its own, and the
predictive step's new state and figures are some fifty of them.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    import jax
    import jax.numpy as jnp

F = TypeVar("F", bound=Callable[..., Any])


class _Deferred:
    """The module ``name``, imported at the first use of one of its attributes.

    Importing JAX takes about a second of a process's start here (0.8 s of a refused ``cnpc run``'s 1.3 s),
    and loading and checking a scenario needs none of it: cnpc's modules take ``jax`` and ``jnp`` from here,
    so the ``cnpc`` command refuses a bad scenario or argument before JAX is imported, and a module's
    ``@jit`` is built at its first call (`jit`).  After the import an attribute costs one dictionary lookup
    more than the module's own.
    """

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str) -> Any:
        module = sys.modules.get(self._name) or importlib.import_module(self._name)
        while _AT_IMPORT:  # each taken off before it runs: it may use JAX itself
            _AT_IMPORT.pop(0)()
        return getattr(module, attr)

    def __repr__(self) -> str:
        return f"<{self._name}, imported at its first use>"


if not TYPE_CHECKING:
    jax = _Deferred("jax")
    jnp = _Deferred("jax.numpy")
_AT_IMPORT: list[Callable[[], Any]] = []
"""What `_when_imported` deferred: run at the first use of `jax` or `jnp` here."""


def _when_imported(setting: Callable[[], Any]) -> None:
    """Run ``setting`` (a change to JAX's configuration) now if JAX is imported, else at its first use here.

    Every program cnpc compiles and every array it makes goes through `jax` or `jnp`, so a setting made so
    is in place before JAX computes anything for cnpc.
    """
    if "jax" in sys.modules:
        setting()
    else:
        _AT_IMPORT.append(setting)


# XLA's CPU fusion emitters (its default on jaxlib 0.10) compile the small scalar kernels of cnpc's loops
# about twice as slowly as its elemental emitters; the option exists on the releases named here, and
# a release without it would refuse every program ("No such compile option"), so no other release gets it.
_ELEMENTAL_EMITTERS = {"xla_cpu_use_fusion_emitters": False}
_MEASURED_ON = ((0, 10),)


def _compiler_options(version: str, fast_compile: str = "1") -> dict[str, Any]:
    """The compile options for a jaxlib of ``version``: the elemental emitters where measured, else none.

    ``fast_compile`` is ``$CNPC_FAST_COMPILE``: ``"0"`` keeps XLA's defaults, whose loops compile in about
    twice the time and ran the default loop 15-20 % faster here (docs/architecture.md, *Compile time*).

    Examples
    --------
    >>> _compiler_options("0.10.2"), _compiler_options("0.11.0"), _compiler_options("0.4.30")
    ({'xla_cpu_use_fusion_emitters': False}, {}, {})
    >>> _compiler_options("0.10.2", fast_compile="0"), _compiler_options("0.10rc1"), _compiler_options("dev")
    ({}, {'xla_cpu_use_fusion_emitters': False}, {})
    """
    release = re.match(r"(\d+)\.(\d+)", version)
    measured = release is not None and (int(release[1]), int(release[2])) in _MEASURED_ON
    return dict(_ELEMENTAL_EMITTERS) if fast_compile != "0" and measured else {}


def _jaxlib_version() -> str:
    """jaxlib's release, read from its installed metadata (importing jaxlib would import its extension)."""
    try:
        return importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:  # a build without metadata: the module says
        return importlib.import_module("jaxlib").__version__


COMPILER_OPTIONS = _compiler_options(_jaxlib_version(), os.environ.get("CNPC_FAST_COMPILE", "1"))
"""XLA's compile options for every program cnpc compiles (`jit`, `cnpc.programs.compiled`)."""


def default_cache_dir() -> Path:
    """Where cnpc keeps what it computes once.

    ``$CNPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/cnpc``, else ``~/.cache/cnpc``.
    """
    if "CNPC_CACHE_DIR" in os.environ:
        return Path(os.environ["CNPC_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cnpc"


@functools.cache
def _trace_state_clean() -> Callable[[], bool]:
    """Whether no trace is under way (JAX refuses compile options on a jit nested in another's trace)."""
    try:
        from jax._src.core import trace_state_clean
    except ImportError:  # a JAX without it: every program compiles with XLA's defaults
        return lambda: False
    return trace_state_clean


class _Jitted:
    """A function jitted twice: with `COMPILER_OPTIONS` where it is called from Python, plainly inside a trace.

    Both jits are made at the first use (a call, `lower` or `plain`), not where a module decorates a function.
    """

    def __init__(self, function: Callable[..., Any], kwargs: dict[str, Any]) -> None:
        self._function, self._kwargs = function, kwargs
        functools.update_wrapper(self, function)

    @functools.cached_property
    def plain(self) -> Any:
        """``jax.jit(function, **kwargs)``, without the options (what `jax.export` takes)."""
        return jax.jit(self._function, **self._kwargs)

    @functools.cached_property
    def _top(self) -> Any:
        if not COMPILER_OPTIONS:
            return self.plain
        return jax.jit(self._function, compiler_options=COMPILER_OPTIONS, **self._kwargs)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return (self._top if _trace_state_clean()() else self.plain)(*args, **kwargs)

    def lower(self, *args: Any, **kwargs: Any) -> Any:
        """The top-level program lowered for ``args`` (``jax.jit(...).lower``): its ``compile()`` takes the options."""
        return self._top.lower(*args, **kwargs)


def jit(function: Callable[..., Any] | None = None, **kwargs: Any) -> Any:
    """``jax.jit(function, **kwargs)``, compiled with `COMPILER_OPTIONS` when called from Python; a decorator
    too, bare or with arguments.

    Inside another function's trace (a scan's body, an outer jit, an eager ``vmap``), it is the plain
    ``jax.jit``: the outer program is what XLA compiles, with the outer's options.  ``.plain`` is the plain
    jit at every level (what `jax.export` takes).

    Examples
    --------
    >>> use_float64()
    >>> @jit(static_argnums=1)
    ... def scaled(x, k):
    ...     return k * x
    >>> float(scaled(2.0, 3)), float(jax.jit(lambda x: scaled(x, 2))(1.5))
    (6.0, 3.0)
    """
    if function is None:
        return functools.partial(jit, **kwargs)
    return _Jitted(function, kwargs)


def float64(function: F) -> F:
    """``function`` run with JAX's 64-bit mode on (``jax.enable_x64(True)``), the caller's mode restored after."""

    @functools.wraps(function)
    def in_float64(*args: Any, **kwargs: Any) -> Any:
        with jax.enable_x64(True):
            return function(*args, **kwargs)

    return in_float64  # type: ignore[return-value]


def use_float64() -> None:
    """Switch JAX's 64-bit mode on for the whole process, for code that calls cnpc's internals directly."""
    jax.config.update("jax_enable_x64", True)


def _weight(x: Any, ans: Any, y: Any) -> Any:
    """The share of x's tangent in ``ans = max(x, y)`` or ``min(x, y)``: 1 where x alone is ``ans``, ½ where
    both are, 0 where y alone is: ``lax._balanced_eq``'s values (1/1, 1/2, 0), without its division."""
    return jnp.where(x == ans, jnp.where(y == ans, 0.5, 1.0), 0.0)


@functools.cache
def _extremum(name: str) -> Any:
    """``jnp.maximum`` or ``jnp.minimum`` (by ``name``) with the derivative by selects, made at its first use."""
    op = getattr(jnp, name)

    @jax.custom_jvp
    def extremum(x: Any, y: Any) -> Any:
        return op(x, y)

    @extremum.defjvp
    def _(primals: tuple, tangents: tuple) -> tuple:
        (x, y), (tx, ty) = primals, tangents
        ans = op(x, y)
        return ans, tx * _weight(x, ans, y) + ty * _weight(y, ans, x)

    return extremum


def maximum(x: Any, y: Any) -> Any:
    """``jnp.maximum``, its derivative JAX's (½ each at a tie), written with selects (see the module)."""
    return _extremum("maximum")(x, y)


def minimum(x: Any, y: Any) -> Any:
    """``jnp.minimum``, its derivative JAX's (½ each at a tie), written with selects (see the module)."""
    return _extremum("minimum")(x, y)


def clip(x: Any, lower: Any, upper: Any) -> Any:
    """``jnp.clip(x, lower, upper)`` by `maximum` and `minimum`: the same values, and the same derivative.

    Examples
    --------
    >>> use_float64()
    >>> [float(v) for v in jax.grad(lambda x: clip(x, 0.0, 1.0).sum())(jnp.array([-1.0, 0.0, 0.5, 1.0, 2.0]))]
    [0.0, 0.5, 1.0, 0.5, 0.0]
    """
    return minimum(upper, maximum(lower, x))


class OneBuffer:
    """The jitted ``function`` called so that its outputs come back in one float64 buffer, split here in NumPy.

    Its value is ``function``'s, bit for bit, as NumPy arrays of the same tree, shapes and dtypes: the
    program is ``function``'s (a nested jit, which XLA inlines) and one concatenation of its outputs.  XLA's
    CPU client makes each output of a program an array of its own, about 3 µs each here, and one transfer
    of a buffer costs about as much as one of them: the predictive step's state, torques and figures are 46
    outputs, and a jitted identity that returns the step's state alone took 110–150 µs a call.

    The outputs' layout (tree, shapes, dtypes) is read at the first call, by ``jax.eval_shape``, which reuses
    that call's trace; it must not change with the arguments (it depends on ``function`` alone), and every
    output must be exact in float64 (floats, integers below 2⁵³, booleans).
    """

    def __init__(self, function: Callable[..., Any]) -> None:
        def packed(*args: Any) -> Any:
            return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(function(*args))])

        self._function, self._packed = function, jit(packed)
        self._layout: tuple | None = None  # the tree; a leaf's (start, end, shape, dtype to cast to or None)

    def __call__(self, *args: Any) -> Any:
        if self._layout is None:
            leaves, tree = jax.tree.flatten(jax.eval_shape(self._function, *args))
            ends = np.cumsum([int(np.prod(x.shape)) for x in leaves]).tolist()
            cast = [None if np.dtype(x.dtype) == np.float64 else np.dtype(x.dtype) for x in leaves]
            self._layout = tree, list(zip([0, *ends[:-1]], ends, [x.shape for x in leaves], cast, strict=True))
        tree, parts = self._layout
        flat = np.asarray(self._packed(*args))
        assert flat.size == parts[-1][1], "the outputs' layout changed with the arguments"
        leaves = [flat[a:b].reshape(shape) if dtype is None else flat[a:b].reshape(shape).astype(dtype)
                  for a, b, shape, dtype in parts]  # fmt: skip
        return jax.tree.unflatten(tree, leaves)


def on_device(value: Any, dtype: Any = None) -> Any:
    """``jnp.asarray(value, dtype)`` for a host value (a NumPy array or scalar, a Python number or sequence of
    numbers), copied to the device by `jax.device_put`: the same values, dtype and weak type, and no program.

    JAX lifts a NumPy array into an array by an eager primitive (``lax.stage``), and makes ``jnp.zeros`` by
    another (``broadcast_in_dim``); each is a program of its own, compiled for every new shape and dtype, 15 to
    40 ms here.  A warm ``cnpc run`` of the default scenario compiled fourteen of them.

    Examples
    --------
    >>> use_float64()
    >>> x = on_device(np.zeros(2))
    >>> (x.dtype, x.weak_type, on_device(0).weak_type, on_device([1, 2], np.float64).dtype)
    (dtype('float64'), False, True, dtype('float64'))
    """
    if dtype is not None or not isinstance(value, (np.ndarray, np.generic, int, float, bool)):
        value = np.asarray(value, dtype=dtype)
    return jax.device_put(value)


_COMPILATION_CACHE = "CNPC_COMPILATION_CACHE"


def use_compilation_cache(*, when_imported: bool = False) -> None:
    """Keep JAX's compiled programs on disk beside the identifiers (``xla-lru/``), for this process and the
    worker processes it starts.

    A second run of a scenario then skips XLA's compilation of the controller step and the
    feedforward training (measured: a 100-sample run from 9.8 s to 4.5 s).  ``CNPC_JAX_CACHE=0`` keeps
    them in memory only.  The ``cnpc`` command calls this, and so does the test suite, in its session's
    own cache folder (its CLI subprocesses and the modules after the first reuse what one compiled).

    Parameters
    ----------
    when_imported : bool
        Leave JAX unimported: its settings are made at cnpc's first use of JAX (`_when_imported`; the
        command's, so that a refusal imports no JAX).  By default JAX is imported and they are made now.
    """
    if os.environ.get("CNPC_JAX_CACHE", "1") == "0":
        return
    os.environ[_COMPILATION_CACHE] = "1"  # inherited by the workers (`inherit_compilation_cache`)
    # ``xla-lru``, not the ``xla`` of the unbounded cache before it: the bounded cache reads an access-time file
    # beside every entry when it evicts, and one entry without one (all of an older ``xla``) failed every later
    # write with a warning.
    options = {"jax_compilation_cache_dir": str(default_cache_dir() / "xla-lru"),
               "jax_persistent_cache_min_compile_time_secs": 0.2,
               # A bounded cache (the least recently used programs go past 2 GiB), and with a bound JAX takes a
               # file lock round every read and write: without one, the workers of `cnpc compare` write and read
               # the same entry at once, and a half-written entry is read back.
               "jax_compilation_cache_max_size": 2 * 2**30}  # fmt: skip

    def settings() -> None:
        for name, value in options.items():
            jax.config.update(name, value)

    if when_imported:
        _when_imported(settings)
    else:
        settings()


def inherit_compilation_cache() -> None:
    """In a worker process: the compilation cache on disk if the process that started it had it on."""
    if os.environ.get(_COMPILATION_CACHE) == "1":
        use_compilation_cache()


__all__ = ["COMPILER_OPTIONS", "OneBuffer", "clip", "default_cache_dir", "float64", "inherit_compilation_cache", "jax",
           "jit", "jnp", "maximum", "minimum", "on_device", "use_compilation_cache", "use_float64"]  # fmt: skip
