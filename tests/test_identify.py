"""The posture identifier: the cell by hand, Appendix D's rule, Jacobians, training, files, cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnpc._jax import jax, jnp
from cnpc.geometry import wrap_angle
from cnpc.identify import (
    Identifier,
    IdentifierError,
    IdentifierSettings,
    Patterns,
    evaluate,
    initial_model,
    load_or_train,
    select_size,
    train,
)
from cnpc.identify.batch import _flatten, _unflatten, levenberg_marquardt
from cnpc.identify.parallel import epoch_plans, window_epoch, window_weights
from cnpc.identify.patterns import features, pose_mse
from cnpc.identify.series import series_epoch, series_pass
from cnpc.identify.validate import window_speeds
from cnpc.nn import excitation, posture
from cnpc.nn.elman import ElmanParams, ElmanState, bipolar_sigmoid, elman_step, init_params, zero_state
from cnpc.nn.excitation import ExcitationSettings, excite
from cnpc.robot import Disturbance, Plant, RobotParams, inverse_dynamics

PLANT = Plant(RobotParams(), Disturbance(), 0.5)
FAST = {  # Appendix D's per-pattern rule, whose epochs these tests count (the LM stages' tests set "lm")
    "training": "patterns",
    "parallel_batch": 1,
    "parallel_stride": 1,
    "train_samples": 200,
    "test_samples": 100,
    "series_epochs": 40,
    "parallel_epochs": 10,
    "restarts": 1,
    "gate": None,  # a short training is poor by design; the gate's own test is in test_predictive
    "excitation": {"max_speed": 0.3, "max_turn": 1.0, "radius": 1.5},  # the slow envelope FAST can learn
}


@pytest.fixture(scope="module")
def trained():
    return train(PLANT, IdentifierSettings(**FAST), seed=0)


def random_model(form: posture.Form, seed: int = 0) -> posture.PostureModel:
    key = jax.random.PRNGKey(seed)
    ni = form.n_inputs
    params = init_params(key, ni, 4, 3, scale=2.0)
    rng = np.random.default_rng(seed)
    return posture.PostureModel(
        params, jnp.asarray(rng.uniform(0.1, 0.9, 4)), jnp.asarray(rng.uniform(0.1, 0.9, 4)),
        jnp.asarray(rng.normal(0, 0.1, ni)), jnp.asarray(rng.uniform(0.5, 2.0, ni)),
        jnp.asarray(rng.normal(0, 0.1, 3)), jnp.asarray(rng.uniform(0.01, 0.2, 3)),
    )  # fmt: skip


HISTORY = (np.array([0.10, 0.20, 0.30]), np.array([0.14, 0.22, 0.35]), np.array([0.01, -0.02]))


def test_elman_cell_by_hand():
    rng = np.random.default_rng(4)
    vh, vc, vb = rng.normal(size=(3, 2)), rng.normal(size=(3, 3)), rng.normal(size=3)
    w, wb = rng.normal(size=(2, 3)), rng.normal(size=2)
    alpha, beta = np.array([0.2, 0.5, 0.8]), np.array([0.9, 0.3, 0.1])
    g, ctx, hid = np.array([0.3, -0.7]), np.array([0.1, 0.2, -0.3]), np.array([0.5, -0.5, 0.25])
    out, state, net = elman_step(ElmanParams(vh, vc, vb, w, wb), alpha, beta, g, ElmanState(ctx, hid))
    context = alpha * ctx + beta * hid  # (4.3)
    net_hand = vh @ g + vc @ context - vb  # (4.4), bias input −1
    h = 2.0 / (1.0 + np.exp(-net_hand)) - 1.0  # (4.5, 4.6)
    np.testing.assert_allclose(state.context, context)
    np.testing.assert_allclose(net, net_hand)
    np.testing.assert_allclose(state.hidden, h)
    np.testing.assert_allclose(out, w @ h - wb)  # (4.7, 4.8)


def test_bipolar_sigmoid_derivative_is_half_one_minus_h_squared():
    x = jnp.linspace(-4, 4, 9)
    h = bipolar_sigmoid(x)
    np.testing.assert_allclose(jax.vmap(jax.grad(bipolar_sigmoid))(x), 0.5 * (1 - h**2), rtol=1e-12)


def test_series_epoch_applies_appendix_d_rule():
    # One pattern, one update: compare with the δ rules of Appendix D written out by hand.
    model = random_model(posture.THESIS, 3)
    qp, q, tp = HISTORY
    tau, q_next = np.array([0.02, 0.01]), np.array([0.2, 0.25, 0.4])
    data = tuple(jnp.asarray(a)[None] for a in (qp, q, tp, tau, q_next))
    rate = 0.1
    vel = jax.tree.map(jnp.zeros_like, model.params)
    new_params, _, _ = series_epoch(model, vel, features(posture.THESIS, 0.5, data), rate, 0.0)
    p = jax.tree.map(np.asarray, model.params)
    g = (np.concatenate([tau, q]) - np.asarray(model.in_mean)) / np.asarray(model.in_std)
    context = np.zeros(4)  # first pattern: α·0 + β·0
    h = np.tanh(0.5 * (p.VH @ g + p.VC @ context - p.Vb))
    out = p.W @ h - p.Wb
    delta_k = (q_next - np.asarray(model.out_mean)) / np.asarray(model.out_std) - out  # e = q − q_m
    delta_h = 0.5 * (1 - h**2) * (p.W.T @ delta_k)
    np.testing.assert_allclose(new_params.W, p.W + rate * np.outer(delta_k, h), rtol=1e-10)
    np.testing.assert_allclose(new_params.Wb, p.Wb + rate * delta_k * -1.0, rtol=1e-10)
    np.testing.assert_allclose(new_params.VH, p.VH + rate * np.outer(delta_h, g), rtol=1e-10)
    np.testing.assert_allclose(new_params.Vb, p.Vb + rate * delta_h * -1.0, rtol=1e-10)
    np.testing.assert_allclose(new_params.VC, p.VC, rtol=1e-12)  # h° = 0 at the first pattern


def _two_patterns() -> tuple:
    """Two consecutive patterns after `HISTORY`: their torques, poses, next poses and device arrays."""
    qp, q, tp = HISTORY
    taus = np.array([[0.02, 0.01], [-0.01, 0.03]])
    qs = np.array([q, [0.18, 0.24, 0.37]])
    q_nexts = np.array([[0.18, 0.24, 0.37], [0.21, 0.27, 0.41]])
    data = tuple(jnp.asarray(a) for a in (np.array([qp, q]), qs, np.array([tp, taus[0]]), taus, q_nexts))
    return taus, qs, q_nexts, data


def test_series_epoch_updates_the_context_weights_by_hand():
    # Two patterns: the second sees a non-zero context h°(2) = α h°(1) + β h(1) = β h(1),
    # and Appendix D moves VC by η δ_h h°ᵀ.
    model = random_model(posture.THESIS, 5)
    taus, qs, q_nexts, data = _two_patterns()
    rate = 0.1
    zero = jax.tree.map(jnp.zeros_like, model.params)
    new_params, _, _ = series_epoch(model, zero, features(posture.THESIS, 0.5, data), rate, 0.0)
    p = jax.tree.map(np.array, model.params)
    alpha, beta = np.asarray(model.alpha), np.asarray(model.beta)
    in_mean, in_std = np.asarray(model.in_mean), np.asarray(model.in_std)
    out_mean, out_std = np.asarray(model.out_mean), np.asarray(model.out_std)
    context, hidden = np.zeros(4), np.zeros(4)
    for k in range(2):
        context = alpha * context + beta * hidden
        g = (np.concatenate([taus[k], qs[k]]) - in_mean) / in_std
        hidden = np.tanh(0.5 * (p.VH @ g + p.VC @ context - p.Vb))
        delta_k = (q_nexts[k] - out_mean) / out_std - (p.W @ hidden - p.Wb)
        delta_h = 0.5 * (1 - hidden**2) * (p.W.T @ delta_k)
        if k == 1:
            assert np.linalg.norm(context) > 0.05  # the rule is exercised with a real context
        p = p._replace(
            W=p.W + rate * np.outer(delta_k, hidden), Wb=p.Wb - rate * delta_k,
            VH=p.VH + rate * np.outer(delta_h, g), VC=p.VC + rate * np.outer(delta_h, context),
            Vb=p.Vb - rate * delta_h,
        )  # fmt: skip
    for name in ("W", "Wb", "VH", "VC", "Vb"):
        np.testing.assert_allclose(getattr(new_params, name), getattr(p, name), rtol=1e-10, atol=1e-14)
    assert not np.allclose(new_params.VC, model.params.VC)


def test_momentum_adds_the_last_step_again():
    # §4.3.5's momentum: v <- mu v - eta g, w <- w + v.  Over two patterns the first step is the plain one
    # (v starts at 0), so the gradients agree and the second update adds mu times the first step; at
    # mu = 0 the program leaves the velocity out (sgd) and the weights are the plain rule's.
    model = random_model(posture.THESIS, 5)
    data = features(posture.THESIS, 0.5, _two_patterns()[3])
    first = jax.tree.map(lambda a: a[:1], data)
    zero = jax.tree.map(jnp.zeros_like, model.params)
    p0, p1 = model.params, series_epoch(model, zero, first, 0.1, 0.0)[0]
    plain, moving = series_epoch(model, zero, data, 0.1, 0.0)[0], series_epoch(model, zero, data, 0.1, 0.5)
    for a, b, w0, w1 in zip(moving[0], plain, p0, p1, strict=True):
        np.testing.assert_allclose(a, b + 0.5 * (w1 - w0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(moving[1].W, moving[0].W - p1.W, rtol=1e-12, atol=1e-15)  # v = the last step


poses = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-6, 6))


@given(poses, poses)
def test_body_form_target_and_compose_are_inverse(q, q_next):
    q, q_next = np.array(q), np.array(q_next)
    raw = posture.BODY.raw_target(q, q_next)
    np.testing.assert_allclose(posture.BODY.compose(q, raw), q_next, atol=1e-12)


@pytest.mark.parametrize("form", posture.FORMS.values(), ids=str)
def test_a_pose_error_is_its_output_error(form):
    # Form.compose is a rotation and a shift of the output, so the one-step MSE (4.10) the series-parallel
    # epochs record from their denormalised outputs and raw targets (series_epoch) is the predicted poses' MSE.
    model = random_model(form)
    rng = np.random.default_rng(7)
    q = rng.uniform(-2, 2, (50, 3)) * [1, 1, 3]
    q_next = q + rng.normal(0, 0.1, (50, 3))
    outputs = rng.normal(0, 1, (50, 3))
    targets = jax.vmap(form.raw_target)(q, q_next)
    poses = jax.vmap(form.compose)(q, outputs * model.out_std + model.out_mean)
    expected = np.mean(np.sum((np.asarray(poses) - q_next) ** 2, axis=-1))
    recorded = pose_mse(outputs * model.out_std + model.out_mean, targets)
    assert float(recorded) == pytest.approx(expected, rel=1e-12)


def test_body_inputs_estimate_the_mean_speeds():
    q_prev = np.array([0.0, 0.0, 0.0])
    q = np.array([0.05 * np.cos(0.1), 0.05 * np.sin(0.1), 0.2])  # moved 5 cm along the mean heading 0.1
    g = posture.BODY.raw_inputs(q_prev, q, np.array([0.1, 0.2]), np.array([0.3, 0.4]), 0.5)
    np.testing.assert_allclose(g, [0.3, 0.4, 0.1, 0.2, 0.1, 0.4], atol=1e-12)


@pytest.mark.parametrize("form", posture.FORMS.values(), ids=str)
def test_thesis_jacobian_matches_autodiff_and_finite_differences(form):
    model = random_model(form)
    state = ElmanState(jnp.full(4, 0.1), jnp.full(4, -0.2))
    qp, q, tp = HISTORY
    tau = np.array([0.03, -0.01])
    thesis = np.asarray(posture.thesis_jacobian(form, 0.5, model, state, qp, q, tp, tau))
    exact = np.asarray(posture.exact_jacobian(form, 0.5, model, state, qp, q, tp, tau))
    h = 1e-6
    fd = np.column_stack(
        [
            (posture.step(form, 0.5, model, state, qp, q, tp, tau + h * e)[0]
             - posture.step(form, 0.5, model, state, qp, q, tp, tau - h * e)[0]) / (2 * h)
            for e in np.eye(2)
        ]
    )  # fmt: skip
    np.testing.assert_allclose(thesis, exact, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(exact, fd, rtol=1e-6, atol=1e-9)


def test_n_step_sensitivity_has_what_the_thesis_drops():
    model = random_model(posture.BODY)
    state = zero_state(4)
    qp, q, tp = HISTORY
    taus = jnp.asarray(np.random.default_rng(0).uniform(-0.05, 0.05, (5, 2)))
    full = np.asarray(posture.rollout_jacobian(posture.BODY, 0.5, model, state, qp, q, tp, taus))
    assert full.shape == (5, 3, 5, 2)
    # Causal: q(k+i) does not depend on later torques.
    for i in range(5):
        np.testing.assert_allclose(full[i, :, i + 1 :, :], 0.0, atol=1e-14)
    # The diagonal blocks are the thesis's one-step Jacobians along the rollout ...
    poses, _ = posture.rollout(posture.BODY, 0.5, model, state, qp, q, tp, taus)
    hist_prev, hist, t_prev, st_i = qp, q, tp, state
    for i in range(5):
        j = posture.thesis_jacobian(posture.BODY, 0.5, model, st_i, hist_prev, hist, t_prev, taus[i])
        np.testing.assert_allclose(full[i, :, i, :], j, rtol=1e-9, atol=1e-12)
        _, st_i, _ = posture.step(posture.BODY, 0.5, model, st_i, hist_prev, hist, t_prev, taus[i])
        hist_prev, hist, t_prev = hist, poses[i], taus[i]
    # ... and the earlier torques move later poses too: the terms the thesis drops are not zero.
    assert np.max(np.abs(full[4, :, 0, :])) > 0.1 * np.max(np.abs(full[4, :, 4, :]))


def test_excitation_is_seeded_and_bounded():
    settings = ExcitationSettings(max_speed=0.3, max_turn=1.0, radius=1.5)
    a, b = excite(PLANT, 300, settings, seed=5), excite(PLANT, 300, settings, seed=5)
    np.testing.assert_array_equal(a.states, b.states)
    c = excite(PLANT, 300, settings, seed=6)
    assert not np.allclose(a.states, c.states)
    assert np.max(np.abs(a.torques)) <= PLANT.robot.max_torque
    assert np.max(np.abs(a.states[:, 3])) < 0.4  # docs/thesis.md D19: speeds within about 0.35 m/s
    assert np.max(np.hypot(a.states[:, 0], a.states[:, 1])) < 2.5
    for kind in ("aprbs", "prbs"):
        open_loop = excite(PLANT, 100, ExcitationSettings(kind=kind, amplitude=0.002), seed=1)
        assert np.max(np.abs(open_loop.torques)) <= 0.002
    wide = excite(PLANT, 1000, ExcitationSettings(), seed=5)  # the default: where the controllers go
    assert 1.0 < np.max(np.abs(wide.states[:, 3])) < 1.8 and np.max(np.abs(wide.states[:, 4])) < 2.6
    assert np.max(np.hypot(wide.states[:, 0], wide.states[:, 1])) < 8.0  # radius 4 m, overshot at 1.5 m/s
    assert set(np.unique(np.abs(excite(PLANT, 50, ExcitationSettings(kind="prbs"), 1).torques))) == {0.005}


def test_the_compiled_excitation_is_the_speed_loop_sample_by_sample():
    # excite's one compiled run against the law of docs/thesis.md D19 written out with the plant's own
    # step: the set-points' speed loop, the dither, the turn back beyond the radius, the torque clip.
    settings = ExcitationSettings(radius=0.3, gain=0.8)
    samples = 1010  # past one RUN_CHUNK, so the run is resumed from its state
    data = excite(PLANT, samples, settings, seed=3)
    rng = np.random.default_rng(3)
    levels = [excitation._levels(rng, samples, settings.hold, lambda lo=lo, hi=hi: rng.uniform(lo, hi))
              for lo, hi in ((-0.45, 1.5), (-2.0, 2.0))]  # fmt: skip
    dither = rng.standard_normal((samples, 2)) * settings.dither
    np.testing.assert_array_equal(data.states[0], PLANT.initial_state([0.0, 0.0, 0.0]))
    limit, turned = PLANT.robot.max_torque, 0
    for k in range(samples):
        s = data.states[k]
        w_target = levels[1][k]
        if np.hypot(s[0], s[1]) > settings.radius:
            turned += 1
            w_target = settings.max_turn * np.clip(wrap_angle(np.arctan2(-s[1], -s[0]) - s[2]), -1.0, 1.0)
        change = settings.gain * (np.array([levels[0][k], w_target]) - s[3:]) + dither[k]
        tau = np.clip(inverse_dynamics(change, PLANT.robot, PLANT.sample_time), -limit, limit)
        np.testing.assert_allclose(data.torques[k], tau, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(data.states[k + 1], PLANT.step(s, tau, k * PLANT.sample_time), rtol=1e-9, atol=1e-12)
    assert turned > 100 and data.torques.shape == (samples, 2) and data.states.shape == (samples + 1, 5)


def test_training_learns_and_is_deterministic(trained):
    ident, report, _ = trained
    assert report.series_curve[-1] < 0.2 * report.series_curve[0]
    assert report.parallel_curve.size == FAST["parallel_epochs"]
    assert report.test["mse_one_step"] < 1e-3
    summary = report.summary()
    for key in ("series_parallel", "parallel", "test", "timing"):
        assert key in summary
    assert set(summary["test"]["five_step_error_m"]) == {"median", "p95"}
    again, _, _ = train(PLANT, IdentifierSettings(**FAST), seed=0)
    np.testing.assert_array_equal(np.asarray(again.model.params.W), np.asarray(ident.model.params.W))


def test_thesis_form_trains_too():
    ident, report, _ = train(PLANT, IdentifierSettings(form="thesis", parallel="thesis", **FAST), seed=0)
    assert ident.form is posture.THESIS and ident.model.params.VH.shape == (8, 5)
    assert report.series_curve[-1] < report.series_curve[0]


def test_save_load_round_trip(trained, tmp_path):
    ident, _, data = trained
    path = ident.save(tmp_path / "ident.npz")
    loaded = Identifier.load(path, RobotParams(), 0.5)
    assert loaded.form == ident.form and loaded.meta["seed"] == 0
    a = evaluate(ident.form, 0.5, ident.model, data["test"])
    b = evaluate(loaded.form, 0.5, loaded.model, data["test"])
    assert a == b
    assert list(tmp_path.iterdir()) == [path]


def test_another_robot_is_refused(trained, tmp_path):
    path = trained[0].save(tmp_path / "ident.npz")
    with pytest.raises(IdentifierError, match=r"another robot: mass 0\.65 \(trained\) vs 0\.9"):
        Identifier.load(path, RobotParams(mass=0.9))
    with pytest.raises(IdentifierError, match=r"Ts = 0\.5 s"):
        Identifier.load(path, RobotParams(), sample_time=0.25)
    Identifier.load(path, RobotParams(limit_wheel_speed=True))  # a servo limit is not another robot


def test_corrupt_files_are_refused(trained, tmp_path):
    good = trained[0].save(tmp_path / "good.npz")
    cases = {
        "text.npz": b"not an npz at all",
        "truncated.npz": good.read_bytes()[:200],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(IdentifierError, match="not a cnpc identifier file"):
            Identifier.load(tmp_path / name)
    with np.load(good) as f:
        arrays = dict(f)
    arrays["params_W"] = arrays["params_W"][:, :2]
    np.savez(tmp_path / "shapes.npz", **arrays)
    with pytest.raises(IdentifierError, match="corrupt identifier file"):
        Identifier.load(tmp_path / "shapes.npz")
    arrays = dict(np.load(good))
    arrays["header"] = np.array(json.dumps({"version": 99, "form": "body"}))
    np.savez(tmp_path / "version.npz", **arrays)
    with pytest.raises(IdentifierError, match="unsupported"):
        Identifier.load(tmp_path / "version.npz")
    with pytest.raises(IdentifierError, match="no such identifier file"):
        Identifier.load(tmp_path / "missing.npz")


def test_cache_trains_once_and_never_overwrites_a_corrupt_entry(tmp_path, monkeypatch):
    settings = IdentifierSettings(**FAST)
    first = load_or_train(PLANT, settings, 0, cache_dir=tmp_path)
    files = list((tmp_path / "identifiers").iterdir())
    assert len(files) == 1

    def no_training(*args, **kwargs):
        raise AssertionError("trained again")

    monkeypatch.setattr("cnpc.identify.cache.train", no_training)
    second = load_or_train(PLANT, settings, 0, cache_dir=tmp_path)
    np.testing.assert_array_equal(np.asarray(first.model.params.W), np.asarray(second.model.params.W))
    files[0].write_bytes(b"garbage")
    with pytest.raises(IdentifierError):
        load_or_train(PLANT, settings, 0, cache_dir=tmp_path)
    assert files[0].read_bytes() == b"garbage"


def test_the_loops_online_update_learns_from_the_new_sample(trained):
    """The one on-line learner (`IdentifierPredictor.learn`, §4.4): one Appendix-D step on the new pattern
    lowers that pattern's error, leaves the given model untouched, and the thesis's Jacobian (5.46-5.48)
    of the updated model is still the exact one."""
    from cnpc.control.predictor import IdentifierPredictor

    ident, _, data = trained
    pat: Patterns = data["test"]
    k = 20
    state = zero_state(ident.hidden)
    args = [jnp.asarray(a[k]) for a in pat.arrays()]
    before = np.asarray(ident.model.params.W).copy()
    model, pred_before = IdentifierPredictor(ident.form, 0.5).learn(ident.model, tuple(state), *args, 0.05)
    after, new_state, _ = posture.step(ident.form, 0.5, model, state, *args[:4])
    assert np.linalg.norm(after - args[4]) < np.linalg.norm(pred_before - args[4])
    j_thesis = posture.thesis_jacobian(ident.form, 0.5, model, new_state, args[1], args[4], args[3], args[3])
    j_exact = posture.exact_jacobian(ident.form, 0.5, model, new_state, args[1], args[4], args[3], args[3])
    np.testing.assert_allclose(j_thesis, j_exact, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(ident.model.params.W), before)


def test_initial_model_normalises_with_the_training_data():
    data = Patterns.from_excitation(excite(PLANT, 200, ExcitationSettings(), 0))
    model = initial_model(IdentifierSettings(), data, 0.5, 0)
    g = jax.vmap(lambda *a: posture.BODY.raw_inputs(*a, 0.5))(*map(jnp.asarray, data.arrays()[:4]))
    normalised = (np.asarray(g) - np.asarray(model.in_mean)) / np.asarray(model.in_std)
    np.testing.assert_allclose(normalised.mean(axis=0), 0.0, atol=1e-10)
    np.testing.assert_allclose(normalised.std(axis=0), 1.0, rtol=1e-10)


def test_size_selection_follows_appendix_g():
    # 20 training patterns: the network learns them and fails on a fresh test set (over-learning),
    # so a node is removed; 400 patterns generalise at once, so the size is kept.
    small = IdentifierSettings(
        train_samples=20, test_samples=200, series_epochs=150, parallel="none", restarts=1, training="patterns"
    )
    over = select_size(PLANT, small, 0, largest=7)
    assert [t["hidden"] for t in over.tried] == [7, 6] and over.picked == 6  # stops at J = 6 inputs
    assert all(t["ratio"] > 2.0 for t in over.tried)  # detected by the default tolerance
    ample = IdentifierSettings(
        train_samples=400, test_samples=200, series_epochs=60, parallel="none", restarts=1, training="patterns"
    )
    kept = select_size(PLANT, ample, 0, largest=7)
    assert kept.picked == 7 and len(kept.tried) == 1 and kept.tried[0]["ratio"] <= 2.0


def test_a_window_is_as_fast_as_its_fastest_sample():
    # Straight along x at 0.1, 0.2, 0.1, 1.2, 0.1, 0.1 m/s over samples of 0.5 s (pose k+1 - pose k = v_k Ts).
    v = np.array([0.1, 0.2, 0.1, 1.2, 0.1, 0.1])
    x = np.concatenate([[0.0], np.cumsum(v * 0.5)])
    poses = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    data = Patterns(np.vstack([poses[:1], poses[:-2]]), poses[:-1], np.zeros((6, 2)), np.zeros((6, 2)), poses[1:])
    # Windows of 2 start at k = 0..4; each sees the sample before it (none at k = 0: at rest) and its own two.
    np.testing.assert_allclose(window_speeds(data, 0.5, 2), [0.2, 0.2, 1.2, 1.2, 1.2])
    w = window_weights(np.array([0.0, 0.6, 1.8]), 0.6)
    np.testing.assert_allclose(w * np.mean(1 / (1 + np.array([0.0, 1.0, 9.0]))), [1.0, 0.5, 0.1])
    np.testing.assert_allclose(w.mean(), 1.0)
    np.testing.assert_array_equal(window_weights(np.array([0.1, 2.0]), None), [1.0, 1.0])


# ---------------------------------------------------------------- Levenberg–Marquardt stages


def _lm_problem(residual):
    def cost(x):
        r = residual(x)
        return r @ r, None

    def normal(x):
        jac = jax.jacfwd(residual)(x)
        return jac.T @ jac, jac.T @ residual(x)

    return cost, normal


def test_levenberg_marquardt_solves_a_linear_least_squares_problem():
    rng = np.random.default_rng(0)
    a, b = jnp.asarray(rng.normal(size=(30, 4))), jnp.asarray(rng.normal(size=30))
    cost, normal = _lm_problem(lambda x: a @ x - b)
    x = levenberg_marquardt(cost, normal, jnp.zeros(4), 50, 0.0)
    np.testing.assert_allclose(np.asarray(x), np.linalg.lstsq(np.asarray(a), np.asarray(b), rcond=None)[0], atol=1e-8)


def test_levenberg_marquardt_walks_the_rosenbrock_valley():
    cost, normal = _lm_problem(lambda x: jnp.stack([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]]))
    steps = []
    x = levenberg_marquardt(cost, normal, jnp.array([-1.2, 1.0]), 200, 0.0, lambda i, _: steps.append(i))
    np.testing.assert_allclose(np.asarray(x), [1.0, 1.0], atol=1e-6)
    assert steps == list(range(1, len(steps) + 1))  # one call per accepted step, in order


def test_the_weights_flatten_and_come_back():
    params = init_params(jax.random.PRNGKey(1), 6, 8, 3)
    flat = _flatten(params)
    assert flat.shape == (8 * 6 + 8 * 8 + 8 + 3 * 8 + 3,)
    back = _unflatten(flat, tuple(a.shape for a in params))
    for a, b in zip(params, back, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_lm_training_fits_both_stages_and_is_deterministic():
    lm = {"series_iterations": 30, "parallel_iterations": 4}
    settings = IdentifierSettings(**{**FAST, "training": "lm", "lm": lm})
    ident, report, data = train(PLANT, settings, seed=0)
    untrained = evaluate(posture.BODY, 0.5, initial_model(settings, data["train"], 0.5, 0), data["test"], 5)
    assert 1 <= report.series_curve.size <= 30 and 1 <= report.parallel_curve.size <= 4
    assert report.series_curve[-1] < report.series_curve[0]
    # measured: 4.3e-5 and 1.1e-3 (the per-pattern rule's 40 epochs of `trained`: 8.0e-4 and 2.3e-2)
    assert report.test["mse_one_step"] < min(1e-4, 1e-3 * untrained["mse_one_step"])
    assert report.test["mse_parallel"] < 3e-3
    again, _, _ = train(PLANT, settings, seed=0)
    np.testing.assert_array_equal(np.asarray(again.model.params.W), np.asarray(ident.model.params.W))


def test_a_batched_parallel_update_sums_its_windows_gradients():
    # identifier.parallel_batch: a row of windows steps along the sum of their gradients at the rate; a row
    # of one is Appendix D's per-pattern update, and padding (mask 0) adds nothing.
    model = random_model(posture.BODY, 4)
    rng = np.random.default_rng(4)
    q = np.cumsum(rng.normal(0, 0.05, (12, 3)), axis=0)
    tau = rng.normal(0, 0.05, (11, 2))
    patterns = Patterns(np.vstack([q[:1], q[:-2]]), q[:-1], np.vstack([np.zeros((1, 2)), tau[:-1]]), tau, q[1:])
    data = patterns.device_arrays()
    _, states = series_pass(posture.BODY, 0.5, model, data)
    weights = jnp.asarray(rng.uniform(0.5, 1.5, 8))
    vel = jax.tree.map(jnp.zeros_like, model.params)

    def epoch(starts, mask, rate):
        rows, keep = jnp.asarray(starts), jnp.asarray(mask, dtype=jnp.float64)
        return window_epoch(posture.BODY, 0.5, 3, model, vel, data, states, rows, keep, weights, rate, 0.0)

    flat = lambda params: np.concatenate([np.ravel(a) for a in params])  # noqa: E731
    p0 = flat(model.params)
    g = [p0 - flat(epoch([[s]], [[1]], 1.0)[0]) for s in (2, 5)]
    both, _, mse = epoch([[2, 5]], [[1, 1]], 0.01)
    np.testing.assert_allclose(flat(both), p0 - 0.01 * (g[0] + g[1]), rtol=1e-12, atol=1e-15)
    padded, _, mse_padded = epoch([[2, 0]], [[1, 0]], 0.01)
    np.testing.assert_allclose(flat(padded), p0 - 0.01 * g[0], rtol=1e-12, atol=1e-15)
    assert float(mse_padded) == pytest.approx(float(epoch([[2]], [[1]], 0.01)[2]), rel=1e-12)
    assert float(mse) > 0
    moving = jax.tree.map(lambda a: jnp.full_like(a, 0.01), model.params)  # momentum under way
    rows, keep = jnp.asarray([[2], [0]]), jnp.asarray([[1.0], [0.0]])
    one = window_epoch(posture.BODY, 0.5, 3, model, moving, data, states, rows[:1], keep[:1], weights, 0.01, 0.9)
    both = window_epoch(posture.BODY, 0.5, 3, model, moving, data, states, rows, keep, weights, 0.01, 0.9)
    for a, b in zip(jax.tree.leaves(one[:2]), jax.tree.leaves(both[:2]), strict=True):
        np.testing.assert_array_equal(a, b)  # a row of padding alone moves nothing, momentum included


STRIDES = [(5996, 16, 1), (5996, 16, 2), (5996, 16, 3), (103, 1, 2), (40, 5, 7)]


@pytest.mark.parametrize(("count", "batch", "stride"), STRIDES)
def test_strided_epochs_see_every_window_once_in_turn(count, batch, stride):
    # identifier.parallel_stride: `stride` epochs in turn train on every window once, in plans of one shape
    # whose rows span the samples of a row of `batch` consecutive windows.
    plans = epoch_plans(count + 4, 5, batch, stride)
    assert len(plans) == stride and len({rows.shape for rows, _ in plans}) == 1
    seen = np.concatenate([rows[mask > 0] for rows, mask in plans])
    np.testing.assert_array_equal(np.sort(seen), np.arange(count))
    for rows, mask in plans:
        real = rows[mask > 0]
        assert np.all(np.diff(real) == stride) and rows.shape[1] == -(-batch // stride)


@pytest.mark.parametrize("seed", [0, 1, 3, 42, 2**31 - 1, 2**40 + 7, -5])
def test_the_numpy_draws_are_jax_randoms_bit_for_bit(seed):
    """`cnpc.nn.prng` against `jax.random` (compiled, as XLA computes it): keys, splits, fold-ins and uniform
    numbers of the networks' shapes and bounds, every bit."""
    from cnpc.nn import prng

    key = jax.random.PRNGKey(seed)
    np.testing.assert_array_equal(prng.key(seed), np.asarray(key))
    np.testing.assert_array_equal(prng.split(prng.key(seed), 5), np.asarray(jax.random.split(key, 5)))
    for draw in (0, 1, 9):
        folded = jax.jit(jax.random.fold_in)(key, draw)
        np.testing.assert_array_equal(prng.fold_in(prng.key(seed), draw), np.asarray(folded))
    for shape, lo, hi in [((8, 6), -0.13, 0.13), ((8, 8), -0.5 / 15**0.5, 0.5 / 15**0.5), ((3,), 0.05, 0.95),
                          ((16, 8), -1 / 6, 1 / 6), ((2,), -1.0, 1.0), ((5, 7), 0.3, 0.7)]:  # fmt: skip
        theirs = jax.jit(lambda k, shape=shape, lo=lo, hi=hi: jax.random.uniform(k, shape, jnp.float64, lo, hi))(key)
        np.testing.assert_array_equal(prng.uniform(prng.key(seed), shape, lo, hi), np.asarray(theirs))


def test_the_initial_weights_are_the_jax_random_ones():
    """`init_params`, `init_mlp` and `initial_model` draw in NumPy the weights `jax.random` drew, bit for bit."""
    from cnpc.control.feedforward import N_INPUTS
    from cnpc.nn.mlp import init_mlp

    key = jax.random.PRNGKey(11)

    @jax.jit
    def elman(k):
        ks = jax.random.split(k, 5)
        fans = (6 + 8 + 1,) * 3 + (8 + 1,) * 2
        shapes = ((8, 6), (8, 8), (8,), (3, 8), (3,))
        return [jax.random.uniform(kk, s, jnp.float64, -0.5 / f**0.5, 0.5 / f**0.5)
                for kk, s, f in zip(ks, shapes, fans, strict=True)]  # fmt: skip

    for ours, theirs in zip(init_params(key, 6, 8, 3), elman(key), strict=True):
        np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
    bound = 0.5 / np.sqrt(N_INPUTS + 1)
    k1, k2 = jax.random.split(key)
    mlp = init_mlp(key, N_INPUTS, 16, 2)
    np.testing.assert_array_equal(np.asarray(mlp.V), jax.random.uniform(k1, (16, N_INPUTS), jnp.float64, -bound, bound))
    np.testing.assert_array_equal(np.asarray(mlp.Vb), jax.random.uniform(k2, (16,), jnp.float64, -bound, bound))
    assert not np.asarray(mlp.W).any() and not np.asarray(mlp.Wb).any()
    settings = IdentifierSettings(hidden=8)
    model = initial_model(settings, Patterns.from_excitation(excite(PLANT, 40, ExcitationSettings(), 0)), 0.5, 3, 2)
    key_w, key_a, key_b = jax.random.split(jax.random.PRNGKey(3), 3)
    ni = settings.posture_form.n_inputs
    for ours, theirs in zip(model.params, init_params(jax.random.fold_in(key_w, 2), ni, 8, 3), strict=True):
        np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
    np.testing.assert_array_equal(np.asarray(model.alpha), jax.random.uniform(key_a, (8,), jnp.float64, 0.05, 0.95))
    np.testing.assert_array_equal(np.asarray(model.beta), jax.random.uniform(key_b, (8,), jnp.float64, 0.05, 0.95))
