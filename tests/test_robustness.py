"""Bad input of every shape: each either runs to a complete folder with strict, finite JSON or is refused.

Property tests (hypothesis) generate scenario dicts, TOML texts and ``--set``
overrides with wrong types, extreme and non-finite numbers, deep nesting, huge
arrays, unknown keys and kinds, degenerate references and obstacles; damaged
identifier files; damaged results folders for ``show`` and ``export``.  Each
must end in a complete result or a `CnpcError` with one line that names the
key, never another exception, never a long wait.

CI runs a few dozen examples of each (a quarter of that of the scenarios that run); ``CNPC_FUZZ_EXAMPLES=3000 pytest
tests/test_robustness.py -s`` runs thousands and prints the counts, and ``CNPC_FUZZ_EXAMPLES=12000 pytest
tests/test_robustness.py -k complete_folder -s`` 3,000 of the scenarios that run (1 h 46 min on one core here,
96 % of them ran).
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import tempfile
import time
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cnpc
from cnpc.control.registry import needs_identifier
from cnpc.errors import CnpcError
from cnpc.identify import Identifier, IdentifierSettings
from cnpc.output import load_metrics, read_trajectory
from cnpc.robot import RobotParams

EXAMPLES = int(os.environ.get("CNPC_FUZZ_EXAMPLES", "30"))
FUZZ = settings(
    max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
# A refusal is a validation, never a run or a training: it takes milliseconds.  The bound catches a pathological
# one (quadratic work on a huge array, deep recursion), not a slow machine: 2 s failed once on a loaded CI machine.
REFUSAL_SECONDS = 15.0
OUTCOMES: dict[str, Counter] = {}

# The fuzzed runs use the classical comparator: a predictive controller would train an identifier for
# every fuzzed [identifier] table and compile a step for every fuzzed [controller] one (a minute each).
# The predictive kinds' own settings are validated by the same schema code, and tested in test_predictive.
QUICK = {"simulation": {"samples": 12}, "controller": {"kind": "kanayama"}}
BASE = cnpc.load_scenario({**QUICK, "obstacles": [{"center": [5.0, 5.0], "size": [0.1, 0.1]}]}).resolved()
WAYPOINTS = {"kind": "waypoints", "points": [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5]], "speed": 0.125}
SECTIONS = ("name", "robot", "simulation", "trajectory", "controller", "identifier", "obstacles")


def _leaves(value: Any, path: tuple = ()) -> list[tuple]:
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _leaves(v, (*path, k))] + ([path] if path else [])
    return [path]


EXTRA_KEYS = [
    ("trajectory", "radius"), ("trajectory", "side"), ("trajectory", "angular_rate"),
    ("trajectory", "samples_per_side"), ("simulation", "duration"), ("identifier", "seed"),
    ("identifier", "learning_rate"), ("planner", "method"), ("planner", "growth"), ("planner", "seed"),
]  # fmt: skip
KEYS = sorted(set(_leaves(BASE) + _leaves({"trajectory": WAYPOINTS}) + EXTRA_KEYS))


def _deep(depth: int, leaf: Any = 1, table: bool = False) -> Any:
    value = leaf
    for _ in range(depth):
        value = {"a": value} if table else [value]
    return value


numbers = st.one_of(
    st.sampled_from([0, -1, 1, 2, 3, 2**31, 2**63, 2**64, 10**10, -(10**12), 4611686018427387904]),
    st.sampled_from([0.0, -0.0, 1e-320, 5e-324, 1e-10, 1e308, -1e308, 1e200, 1.1e9, math.inf, -math.inf, math.nan]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**20), 10**20),
    st.floats(-3.0, 3.0),
)
strings = st.one_of(
    st.sampled_from(["", "circle", "square", "magic", "../x", "/abs", "a\x00b", "x" * 300, "rk4", "thesis"]),
    st.text(max_size=20),
)
containers = st.recursive(
    st.one_of(numbers, strings, st.booleans()),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(["a", "kind", "x"]), inner, max_size=3)
    ),
    max_leaves=8,
)
deep = st.builds(_deep, st.sampled_from([20, 100, 600]), st.just(1), st.booleans())
huge = st.builds(lambda n: [[0.0, float(i)] for i in range(n)], st.sampled_from([1, 3, 20_001]))
weird = st.one_of(containers, deep, huge)
mild = st.one_of(st.floats(0.05, 3.0), st.integers(2, 40))  # plausible values: many of these run


@st.composite
def scenario_dicts(draw: st.DrawFn) -> tuple[dict, list[tuple]]:
    data = json.loads(json.dumps(BASE))
    paths = []
    if draw(st.booleans()):
        data["trajectory"] = dict(WAYPOINTS)
    if draw(st.booleans()):
        data["trajectory"] = {"kind": draw(st.sampled_from(["circle", "square", "lemniscate", "spiral"]))}
        paths.append(("trajectory", "kind"))
    for _ in range(draw(st.integers(0, 3))):
        if draw(st.integers(0, 9)) == 0:
            path = (draw(st.sampled_from(SECTIONS)), draw(st.sampled_from(["bogus", "Q", "kind"])))
        else:
            path = draw(st.sampled_from(KEYS))
        node = data
        for part in path[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[path[-1]] = draw(st.one_of(mild, mild, weird))
        paths.append(path)
    return data, paths


def _tally(test: str, outcome: str) -> None:
    OUTCOMES.setdefault(test, Counter())[outcome] += 1


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    for test, counts in OUTCOMES.items():
        print(f"\n{test}: {sum(counts.values())} examples, {dict(counts)}")


def _assert_refusal(exc: CnpcError, keys: list[str] | None = None) -> None:
    text = str(exc)
    assert "\n" not in text and 0 < len(text) <= 400, text
    if keys is not None:
        assert any(key in text for key in keys) or text.startswith("scenario"), text


def _run_to_folder(scenario: cnpc.Scenario, where: Path) -> str:
    if scenario.reference().samples * scenario.simulation.substeps > 200_000:
        return "accepted (too long to run here)"
    if needs_identifier(scenario.controller) and scenario.identifier != IdentifierSettings():
        return "accepted (would train an identifier)"
    try:
        result = cnpc.run(scenario)
        out = result.save(where / "out")
    except CnpcError as exc:  # a run that cannot be written (non-finite results) is refused too
        _assert_refusal(exc)
        return "refused after the run"
    _assert_whole_folder(out, scenario, result)
    return "ran"


def _assert_whole_folder(out: Path, scenario: cnpc.Scenario, result: cnpc.RunResult) -> None:
    """A saved run's folder: strict JSON metrics, the whole trajectory, a scenario.toml that loads back the same.

    The run's samples are its reference's: a re-planned one (a detour) may be longer than the scenario's.
    """
    metrics = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert metrics["samples"] == result.reference.samples >= scenario.reference().samples
    assert read_trajectory(out).shape == (metrics["samples"], 15)
    assert cnpc.load_scenario(out / "scenario.toml").resolved() == scenario.resolved()


def _check_scenario(source: Any, keys: list[str] | None, overrides: list[str] = ()) -> str:
    start = time.perf_counter()
    try:
        scenario = cnpc.load_scenario(source, list(overrides))
    except CnpcError as exc:
        took = time.perf_counter() - start
        assert took < REFUSAL_SECONDS, f"refusal took {took:.1f} s: {exc}"
        _assert_refusal(exc, keys)
        return "refused"
    with tempfile.TemporaryDirectory() as tmp:
        return _run_to_folder(scenario, Path(tmp))


@FUZZ
@given(scenario_dicts())
def test_scenario_dicts_run_or_are_refused_naming_a_key(case):
    data, paths = case
    keys = [p[0] for p in paths] + [".".join(map(str, p)) for p in paths]
    _tally("dicts", _check_scenario(data, keys))


@FUZZ
@given(scenario_dicts(), st.sampled_from(["plain", "bom", "truncate", "flip", "deep"]), st.integers(0, 10_000))
def test_toml_texts_run_or_are_refused(case, damage, where):
    data, _ = case
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError, RecursionError):  # tomli-w refuses odd values and deep nesting
        text = "robot = 1\n"
    raw = text.encode("utf-8", "surrogatepass")
    if damage == "bom":
        raw = b"\xef\xbb\xbf" + raw
    elif damage == "truncate":
        raw = raw[: where % (len(raw) + 1)]
    elif damage == "flip" and raw:
        i = where % len(raw)
        raw = raw[:i] + bytes([raw[i] ^ 0x55]) + raw[i + 1 :]
    elif damage == "deep":
        raw = b"a = " + b"[" * (where % 2000) + b"]" * (where % 2000) + b"\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case.toml"
        path.write_bytes(raw)
        _tally("toml", _check_scenario(path, None))


override_keys = st.one_of(
    st.sampled_from([".".join(map(str, k)) for k in KEYS]), st.text(max_size=12), st.just("a." * 40 + "b")
)
override_values = st.one_of(
    st.floats(0.05, 3.0).map(repr),
    st.integers(2, 40).map(str),
    st.sampled_from(["1e308", "-1", "nan", "inf", "[", "[[1,2],[3]]", '"x"', "circle", "true", "{a=1}", ""]),
    st.builds(lambda n: "[" * n + "]" * n, st.sampled_from([10, 400, 3000])),
    st.text(max_size=30),
)


@FUZZ
@given(st.lists(st.tuples(override_keys, override_values), min_size=1, max_size=3))
def test_overrides_run_or_are_refused(pairs):
    overrides = [f"{k}={v}" for k, v in pairs]
    _tally("overrides", _check_scenario(QUICK, None, overrides))


# ---------------------------------------------------------------- scenarios that run

RUNNABLE_EXAMPLES = max(8, EXAMPLES // 4)  # each runs a closed loop, compiles and writes its plots: 5-40 s
KINDS = ["kanayama", "nmpc", "neural", "pid", "inverse-dynamics"]
# The predictive kinds predict with an identifier trained once for the session (a few seconds): the default
# robot (its limit on or off: the identifier of a limited robot is the unclipped one) and this table.
FAST_IDENTIFIER = {
    "train_samples": 300, "test_samples": 100, "series_epochs": 40, "parallel_epochs": 10, "restarts": 1,
    "restart_epochs": 5, "retrains": 0, "seed": 0, "parallel_batch": 1, "parallel_stride": 1,
}  # fmt: skip
span = st.floats(-2.0, 2.0)


@st.composite
def runnable_scenarios(draw: st.DrawFn) -> dict:
    """Scenarios inside every bound, of every kind of reference, obstacle layout, robot and controller."""
    kind = draw(st.sampled_from(KINDS))
    learns = kind not in ("kanayama", "nmpc")  # predicts with the session's identifier
    trajectory = draw(
        st.one_of(
            st.fixed_dictionaries({"kind": st.just("lemniscate"), "center": st.tuples(span, span),
                                   "amplitude": st.tuples(st.floats(0.2, 1.5), st.floats(0.2, 1.5)),
                                   "period": st.floats(40.0, 150.0)}),
            st.fixed_dictionaries({"kind": st.just("circle"), "center": st.tuples(span, span),
                                   "radius": st.floats(0.2, 2.0),
                                   "angular_rate": st.floats(0.03, 0.15) | st.floats(-0.15, -0.03)}),
            st.fixed_dictionaries({"kind": st.just("square"), "origin": st.tuples(span, span),
                                   "side": st.floats(0.3, 2.0), "samples_per_side": st.integers(8, 30)}),
            st.fixed_dictionaries({"kind": st.just("waypoints"),
                                   "points": st.lists(st.tuples(span, span), min_size=2, max_size=5,
                                                      unique_by=lambda p: (round(p[0], 3), round(p[1], 3))),
                                   "speed": st.floats(0.05, 0.2)}),
        )
    )  # fmt: skip
    simulation: dict[str, Any] = {"samples": draw(st.integers(8, 30)), "seed": draw(st.integers(0, 10_000))}
    robot = {"limit_wheel_speed": draw(st.booleans())}
    controller: dict[str, Any] = {"kind": kind}
    if not learns:  # a plant of its own (the identifier's cache key holds the robot and the disturbance)
        simulation["disturbance"] = {"amplitude": draw(st.floats(0.0, 0.02)), "frequency": draw(st.floats(0.0, 5.0))}
        robot.update(
            mass=draw(st.floats(0.3, 2.0)), inertia=draw(st.floats(0.05, 1.0)), wheel_base=draw(st.floats(0.06, 0.3)),
            wheel_radius=draw(st.floats(0.015, 0.08)), max_torque=draw(st.floats(0.1, 1.0)),
            max_speed=draw(st.floats(0.12, 0.6)),
        )  # fmt: skip
        if kind == "nmpc":
            controller["horizon"] = draw(st.integers(2, 6))
    else:
        controller.update(horizon=draw(st.sampled_from([1, 3])), online_rate=draw(st.sampled_from([0.0, 0.005])))
    obstacles = [
        {"center": [draw(span), draw(span)], "size": [draw(st.floats(0.05, 0.4)), draw(st.floats(0.05, 0.4))]}
        for _ in range(draw(st.integers(0, 2)))
    ]
    data = {"robot": robot, "simulation": simulation, "trajectory": trajectory, "controller": controller}
    if obstacles:
        data["obstacles"] = obstacles
    if learns:
        data["identifier"] = dict(FAST_IDENTIFIER)
    return data


@settings(max_examples=RUNNABLE_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(runnable_scenarios())
def test_scenarios_inside_the_bounds_run_to_a_complete_folder(data):
    """Issue 20, item 3: valid scenarios of every kind run (at least 40 % of them; the rest are refused with
    one line: a planner that finds no way round, an obstacle on the start), and their outputs are whole."""
    start = time.perf_counter()
    try:
        scenario = cnpc.load_scenario(data)
        result = cnpc.run(scenario)
    except CnpcError as exc:
        _assert_refusal(exc)
        _tally("runnable", "refused")
        _tally(f"runnable, {data['controller']['kind']}", "refused")
        return
    assert time.perf_counter() - start < 300
    torques = np.asarray(result.torques)
    assert np.all(np.isfinite(torques)) and np.all(np.isfinite(result.pose))
    assert np.abs(torques).max() <= scenario.robot.max_torque * (1 + 1e-12)
    with tempfile.TemporaryDirectory() as tmp:
        out = result.save(Path(tmp) / "out")
        _assert_whole_folder(out, scenario, result)
        assert sorted(p.name for p in (out / "plots").iterdir()), "no plots"
    _tally("runnable", "ran")
    _tally(f"runnable, {data['controller']['kind']}", "ran")


@pytest.fixture(scope="module", autouse=True)
def at_least_two_in_five_run():
    yield
    counts = OUTCOMES.get("runnable")
    if counts and sum(counts.values()) >= 8:  # the whole generator ran (not one test picked with -k)
        assert counts["ran"] >= 0.4 * sum(counts.values()), dict(counts)


# ---------------------------------------------------------------- saved identifiers


@pytest.fixture(scope="module")
def identifier_file(tmp_path_factory, default_identifier):
    # The session's default identifier, which the suite trains once: a tiny one trained here compiled a training
    # of its own shapes (9 s of this module's setup)
    return default_identifier.save(tmp_path_factory.mktemp("ident") / "identifier.npz")


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers, strings),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=6,
)


@FUZZ
@given(
    st.sampled_from(["header-value", "header-key", "header-drop", "array", "bytes", "deep"]),
    st.sampled_from(["version", "form", "sample_time", "robot", "meta"]),
    json_values,
    st.integers(0, 10**6),
)
def test_damaged_identifier_files_load_or_are_refused(identifier_file, damage, key, value, where):
    with np.load(identifier_file) as f:
        arrays = dict(f)
    header = json.loads(str(arrays["header"]))
    raw = None
    if damage == "header-value":
        header[key] = value
    elif damage == "header-key":
        header = value
    elif damage == "header-drop":
        header.pop(key)
    elif damage == "deep":
        header["meta"] = _deep(where % 3000 + 1, 1, where % 2 == 0)
    elif damage == "array":
        name = sorted(arrays)[where % len(arrays)]
        if name != "header":
            try:
                arrays[name] = np.asarray(value if not isinstance(value, dict) else [1], dtype=object).astype(str)
            except ValueError:  # a ragged list
                arrays[name] = np.array(["x"])
            if where % 3 == 0:
                arrays[name] = np.full((where % 7,), np.nan)
    buffer = io.BytesIO()
    try:
        arrays["header"] = np.array(json.dumps(header))
    except (TypeError, ValueError, RecursionError):
        arrays["header"] = np.array("{")
    np.savez(buffer, **arrays)
    raw = buffer.getvalue()
    if damage == "bytes":
        raw = identifier_file.read_bytes()
        i = where % len(raw)
        raw = raw[:i] + bytes([raw[i] ^ 0xFF]) + raw[i + 1 :] if where % 2 else raw[:i]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "damaged.npz"
        path.write_bytes(raw)
        try:
            ident = Identifier.load(path, RobotParams(), 0.5)
        except CnpcError as exc:
            _assert_refusal(exc)
            _tally("identifier files", "refused")
            return
        assert all(np.all(np.isfinite(np.asarray(a))) for a in ident.model.params)
        _tally("identifier files", "loaded")


# ---------------------------------------------------------------- damaged results folders


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    scenario = {
        "trajectory": {"kind": "square"},
        "simulation": {"samples": 20},
        "robot": {"limit_wheel_speed": True},
        "controller": {"kind": "kanayama"},
    }
    return cnpc.run(scenario).save(tmp_path_factory.mktemp("run") / "sq")


@FUZZ
@given(
    st.sampled_from(["metrics.json", "trajectory.csv", "scenario.toml", ".cnpc.json"]),
    st.sampled_from(["truncate", "flip", "replace", "delete", "folder", "json"]),
    json_values,
    st.integers(0, 10**6),
)
def test_show_and_export_on_damaged_folders(run_folder, name, damage, value, where):
    from rich.console import Console

    from cnpc.tables import print_metrics

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        shutil.copytree(run_folder, folder)
        path = folder / name
        raw = path.read_bytes()
        if damage == "truncate":
            path.write_bytes(raw[: where % (len(raw) + 1)])
        elif damage == "flip" and raw:
            i = where % len(raw)
            path.write_bytes(raw[:i] + bytes([raw[i] ^ 0x20]) + raw[i + 1 :])
        elif damage == "replace":
            path.write_text(str(value))
        elif damage == "delete":
            path.unlink()
        elif damage == "folder":
            path.unlink()
            path.mkdir()
        elif damage == "json":
            path.write_text(json.dumps({"mse": value, "samples": value}))
        outcomes = []
        try:
            metrics = load_metrics(folder)
            print_metrics(Console(file=io.StringIO(), width=100), metrics, "damaged")
            outcomes.append("shown")
        except CnpcError as exc:
            _assert_refusal(exc)
            outcomes.append("show refused")
        try:
            cnpc.export_boebot(folder)
            outcomes.append("exported")
        except CnpcError as exc:
            _assert_refusal(exc)
            outcomes.append("export refused")
        _tally("damaged folders", " / ".join(outcomes))


def test_a_foreign_zip_is_not_an_identifier(tmp_path):
    path = tmp_path / "x.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("header.npy", b"\x93NUMPY nonsense")
    with pytest.raises(CnpcError, match="not a cnpc identifier file"):
        Identifier.load(path)
