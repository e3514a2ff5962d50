"""tcjax.models: shapes, dropout, the paper's parameter count, conv variants, real train steps."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx
from jax import lax

from tcjax import models
from tcjax.models import conv3d
from tcjax.models.pvh_net import max_pool_2x2x2
from tcjax.training import trainer

TINY = dict(volume_size=14, conv_features=(4, 6, 6, 6), fc_features=(16, 16))


def _init(make, seed: int = 0) -> nnx.Module:
    """``make(rngs=...)`` initialised under one jit compiled without XLA's optimisations
    (trainer.FAST_COMPILE): eager initialisation dispatches and compiles every kernel's sampler
    on its own."""
    graphdef = nnx.graphdef(nnx.eval_shape(lambda: make(rngs=nnx.Rngs(seed))))
    key = jax.random.key(seed)
    init = jax.jit(lambda k: nnx.state(make(rngs=nnx.Rngs(k)))).lower(key)
    return nnx.merge(graphdef, init.compile(trainer.FAST_COMPILE)(key))


@functools.partial(jax.jit, static_argnums=0, compiler_options=trainer.FAST_COMPILE)
def _run(graphdef: nnx.GraphDef, state: nnx.State, inputs: jax.Array,
         dropout_key: jax.Array | None = None) -> jax.Array:
    """The module's output, jitted (eager dispatch of each op is slow on a busy 2-core box) without
    XLA's optimisations (each is run a few times); with a dropout key, from a call with
    ``rngs``."""
    module = nnx.merge(graphdef, state)
    if dropout_key is None:
        return module(inputs)
    return module(inputs, rngs=nnx.Rngs(dropout=dropout_key))


def _apply(module: nnx.Module, inputs: jax.Array, dropout_key: jax.Array | None = None):
    return _run(*nnx.split(module), inputs, dropout_key)


def _params(module: nnx.Module) -> int:
    return sum(int(np.prod(p.shape)) for p in jax.tree.leaves(nnx.state(module, nnx.Param)))


@functools.partial(jax.jit, static_argnums=(2, 3))
def _lax_conv(x, w, strides, padding):
    return lax.conv_general_dilated(x, w, strides, padding,
                                    dimension_numbers=("NDHWC", "DHWIO", "NDHWC"),
                                    precision=lax.Precision.HIGHEST)


def test_pvh_net_parameter_count_matches_the_paper_table():
    """Table 1 at J = 26 on 30³, counted from the layer sizes as PyTorch's Conv3d/Linear do."""
    conv = [(5, 1, 64), (3, 64, 96), (3, 96, 96), (3, 96, 96)]
    edge = 30 // 2 // 2 // 2                 # Conv1 stride 2 (pad 2): 15; two pools: 7, 3
    fc = [(edge ** 3 * 96, 1024), (1024, 1024), (1024, 78)]
    expected = (sum(k ** 3 * c_in * c_out + c_out for k, c_in, c_out in conv)
                + sum(f_in * f_out + f_out for f_in, f_out in fc))
    net = nnx.eval_shape(lambda: models.PVHNet(26, rngs=nnx.Rngs(0)))
    assert _params(net) == expected == 4_456_686


def test_he_init_keeps_the_relu_layers_variance_and_leaves_the_read_out_lecun():
    # Kernel std: He sqrt(2 / fan_in) for every ReLU layer, LeCun sqrt(1 / fan_in) for FC3.
    nets = {init: _init(functools.partial(models.PVHNet, 26, conv_features=(32, 32, 32, 32),
                                          fc_features=(256, 256), kernel_init=init))
            for init in ("lecun_normal", "he_normal")}
    for init, gain in (("lecun_normal", 1.0), ("he_normal", 2.0)):
        net = nets[init]
        for layer in [*net.convs, *net.fcs[:-1]]:
            kernel = np.asarray(layer.kernel[...])
            fan_in = kernel[..., 0].size
            assert kernel.std() == pytest.approx(np.sqrt(gain / fan_in), rel=0.1), init
        read_out = np.asarray(net.fcs[-1].kernel[...])
        assert read_out.std() == pytest.approx(np.sqrt(1.0 / read_out.shape[0]), rel=0.1)
    with pytest.raises(ValueError, match="kernel_init: expected one of"):
        nnx.eval_shape(lambda: models.PVHNet(7, **TINY, kernel_init="glorot", rngs=nnx.Rngs(0)))


def test_pvh_net_rejects_bad_input():
    net = nnx.eval_shape(lambda: models.PVHNet(7, **TINY, rngs=nnx.Rngs(0)))  # checked first
    with pytest.raises(ValueError, match=r"volume_BxDxDxDx1.*\(B, 14, 14, 14, 1\)"):
        net(jnp.zeros((2, 14, 14, 14)))
    with pytest.raises(ValueError, match="floating"):
        net(jnp.zeros((2, 14, 14, 14, 1), jnp.uint8))
    with pytest.raises(ValueError, match="conv_impl"):
        nnx.eval_shape(lambda: models.PVHNet(7, **TINY, conv_impl="fft", rngs=nnx.Rngs(0)))


def test_dropout_only_with_rngs_and_reproducible_per_key():
    # Dropout does not depend on how convolutions are computed; "xla" compiles fastest.
    net = _init(functools.partial(models.PVHNet, 5, **TINY, dropout_rate=0.5, conv_impl="xla"))
    volume = jax.random.uniform(jax.random.key(1), (2, 14, 14, 14, 1))
    np.testing.assert_array_equal(_apply(net, volume), _apply(net, volume))
    a = _apply(net, volume, jax.random.key(3))
    b = _apply(net, volume, jax.random.key(3))
    c = _apply(net, volume, jax.random.key(4))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a, _apply(net, volume))
    no_dropout = _init(functools.partial(models.PVHNet, 5, **TINY, dropout_rate=0.0,
                                         conv_impl="xla"))
    np.testing.assert_array_equal(_apply(no_dropout, volume, jax.random.key(3)),
                                  _apply(no_dropout, volume))


@functools.partial(jax.jit, static_argnums=0, compiler_options=trainer.FAST_COMPILE)
def _value_and_vjp(conv, x, w, key):
    """conv(x, w) and its (dx, dw) for a random cotangent drawn from ``key`` (run once: compiled
    without XLA's optimisations)."""
    y, vjp = jax.vjp(conv, x, w)
    return y, vjp(jax.random.normal(key, y.shape))


@pytest.mark.parametrize("m, atol", [(2, 1e-5), (5, 2e-4)])
def test_winograd_conv_matches_lax_conv_and_its_gradients(m, atol):
    kx, kw, ky = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(kx, (2, 9, 7, 5, 6))       # edges not multiples of m: ragged tiles
    w = jax.random.normal(kw, (3, 3, 3, 6, 4)) / np.sqrt(27 * 6)
    ours, grads = _value_and_vjp(functools.partial(conv3d.winograd_conv3d, m=m), x, w, ky)
    ref, ref_grads = _value_and_vjp(lambda x, w: _lax_conv(x, w, (1, 1, 1), "SAME"), x, w, ky)
    np.testing.assert_allclose(ours, ref, atol=atol)
    for got, want in zip(grads, ref_grads, strict=True):
        np.testing.assert_allclose(got, want, atol=atol * 5, rtol=1e-4)


def test_patch_conv_matches_lax_conv_and_its_gradients():
    # Uneven kernel, strides and padding per axis; the paper's Conv1 (5³, stride 2, pad 2) runs
    # through it in test_conv_impls_give_the_same_network_and_shapes.
    kernel, strides, padding = (5, 3, 2), (2, 1, 3), ((2, 2), (1, 0), (0, 1))
    kx, kw, ky = jax.random.split(jax.random.key(1), 3)
    x = jax.random.normal(kx, (2, 10, 9, 8, 3))
    w = jax.random.normal(kw, (*kernel, 3, 5))
    ours, grads = _value_and_vjp(
        lambda x, w: conv3d.patch_conv3d(x, w, strides, padding), x, w, ky)
    ref, ref_grads = _value_and_vjp(lambda x, w: _lax_conv(x, w, strides, padding), x, w, ky)
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-4)
    for got, want in zip(grads, ref_grads, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_winograd_transforms_compute_a_correlation():
    """The 1-D identity the 3-D transform is built on, for every supported tile size."""
    rng = np.random.default_rng(0)
    for m in range(1, 7):
        bt, g, at = conv3d.winograd_matrices(m)
        d, f = rng.normal(size=m + 2), rng.normal(size=3)
        want = np.correlate(d, f, mode="valid")
        np.testing.assert_allclose(at @ ((g @ f) * (bt @ d)), want, atol=1e-4)


def test_conv_impls_give_the_same_network_and_shapes():
    volume = jax.random.uniform(jax.random.key(2), (3, 14, 14, 14, 1))
    outs = [_apply(_init(functools.partial(models.PVHNet, 5, **TINY, conv_impl=impl)), volume)
            for impl in conv3d.CONV_IMPLS]
    assert all(out.shape == (3, 5, 3) and out.dtype == jnp.float32 for out in outs)
    for out in outs[1:]:
        np.testing.assert_allclose(out, outs[0], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("residual", [False, True])
def test_temporal_lstm_shapes_and_reads_the_whole_window(residual):
    lstm = models.TemporalLSTM(4, hidden_size=8, num_layers=2, residual=residual,
                               rngs=nnx.Rngs(0))
    # A trained read-out (the residual one starts at zero and would hide the recurrence).
    lstm.readout.kernel[...] = jax.random.normal(jax.random.key(1), lstm.readout.kernel.shape)
    x = jax.random.normal(jax.random.key(0), (3, 5, 12))
    y = _apply(lstm, x)
    assert y.shape == (3, 4, 3)
    assert len(lstm.layers) == 2
    # The oldest frame reaches the output through both layers' recurrences.
    assert not np.allclose(_apply(lstm, x.at[:, 0].add(1.0)), y)
    # Windows are independent: changing one leaves the others' outputs alone.
    np.testing.assert_allclose(_apply(lstm, x.at[0].add(1.0))[1:], y[1:], rtol=1e-6)
    with pytest.raises(ValueError, match=r"estimates_BxTxF.*\(B, T, 12\)"):
        lstm(x[..., :9])


def test_residual_models_start_as_their_baselines():
    """Untrained, the residual TSP model returns the window's last estimate and the residual
    fusion the streams' average; the plain forms do neither."""
    x = jax.random.normal(jax.random.key(0), (3, 5, 12))
    last = x[:, -1].reshape(3, 4, 3)
    residual = models.TemporalLSTM(4, hidden_size=8, rngs=nnx.Rngs(0))
    np.testing.assert_allclose(_apply(residual, x), last, rtol=1e-6)
    plain = models.TemporalLSTM(4, hidden_size=8, residual=False, rngs=nnx.Rngs(0))
    assert np.abs(_apply(plain, x) - last).max() > 0.1

    kv, ki = jax.random.split(jax.random.key(1))
    vision, imu = jax.random.normal(kv, (4, 6, 3)), jax.random.normal(ki, (4, 6, 3))
    average = models.average_fusion(vision, imu)
    fused = models.Fusion(6, rngs=nnx.Rngs(0))(vision, imu)
    np.testing.assert_allclose(fused, average, rtol=1e-6)
    fused_plain = models.Fusion(6, residual=False, rngs=nnx.Rngs(0))(vision, imu)
    assert np.abs(fused_plain - average).max() > 0.1


def test_fusion_residual_adds_the_average_to_the_same_readout():
    """With equal weights, the residual fusion is the plain one plus the streams' average."""
    kv, ki = jax.random.split(jax.random.key(0))
    vision, imu = jax.random.normal(kv, (4, 6, 3)), jax.random.normal(ki, (4, 6, 3))
    plain = models.Fusion(6, hidden_size=64, residual=False, rngs=nnx.Rngs(0))
    residual = models.Fusion(6, hidden_size=64, residual=True, rngs=nnx.Rngs(1))
    nnx.update(residual, nnx.state(plain))
    average = models.average_fusion(vision, imu)
    assert np.abs(plain(vision, imu)).max() > 0.1
    np.testing.assert_allclose(residual(vision, imu) - plain(vision, imu), average, atol=1e-5)
    assert _params(plain) == _params(residual) == (36 * 64 + 64) + (64 * 18 + 18)
    np.testing.assert_allclose(average, (vision + imu) / 2)
    with pytest.raises(ValueError, match=r"imu_BxJx3.*\(4, 6, 3\)"):
        models.average_fusion(vision, imu[:, :5])


def _pvh_net_call(model, batch, dropout_key):
    rngs = None if dropout_key is None else nnx.Rngs(dropout=dropout_key)
    return model(batch["inputs"], rngs=rngs)


def _lstm_call(model, batch, dropout_key):
    return model(batch["inputs"])


@pytest.mark.parametrize("make, predict, inputs_shape", [
    pytest.param(lambda rngs: models.PVHNet(5, **TINY, dropout_rate=0.1, rngs=rngs),
                 _pvh_net_call, (4, 14, 14, 14, 1), id="pvh_net",
                 marks=pytest.mark.heavy),  # 7-10 CPU-s, most of it compiling the step
    pytest.param(lambda rngs: models.TemporalLSTM(5, hidden_size=16, rngs=rngs), _lstm_call,
                 (4, 5, 15), id="lstm"),
])
def test_the_trainers_step_lowers_the_loss_on_a_fixed_batch(make, predict, inputs_shape):
    task = trainer.Task(name="model", key=inputs_shape, make_model=make, predict=predict,
                        optimizer=optax.rmsprop(3e-3))
    fresh = trainer.Trainer(task, trainer.make_mesh())
    kx, ky, kd = jax.random.split(jax.random.key(0), 3)
    batch = fresh.shard({"inputs": np.asarray(jax.random.uniform(kx, inputs_shape)),
                         "targets": np.asarray(jax.random.normal(ky, (4, 5, 3)))})
    state = fresh.init(jax.random.key(1), trainer.FAST_COMPILE)  # compiled fast: run once
    losses = []
    for _ in range(30):
        state, step_metrics = fresh.train_step(state, batch, kd)
        losses.append(float(step_metrics["loss"]))
    assert int(state.step) == 30
    assert fresh.train_step._cache_size() == 1
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])


@pytest.mark.parametrize("make, predict, inputs_shape", [
    pytest.param(lambda rngs: models.PVHNet(5, **TINY, conv_impl="winograd", rngs=rngs),
                 _pvh_net_call, (4, 14, 14, 14, 1), id="pvh_net",
                 marks=pytest.mark.heavy),  # 35 CPU-s: XLA's defaults compile Winograd slowly
    pytest.param(lambda rngs: models.TemporalLSTM(5, hidden_size=16, rngs=rngs), _lstm_call,
                 (4, 5, 15), id="lstm"),
])
def test_the_steps_compiler_options_leave_the_training_as_xlas_defaults_train(
        make, predict, inputs_shape, monkeypatch):
    """trainer.STEP_COMPILE (LLVM's O1 on CPU, for compile time) trains as XLA's defaults do,
    to float rounding."""
    task = trainer.Task(name="model", key=inputs_shape, make_model=make, predict=predict,
                        optimizer=optax.adam(1e-2))
    kx, ky, kd = jax.random.split(jax.random.key(0), 3)
    batch = {"inputs": np.asarray(jax.random.uniform(kx, inputs_shape)),
             "targets": np.asarray(jax.random.normal(ky, (4, 5, 3)))}

    def train(options):
        monkeypatch.setattr(trainer, "STEP_COMPILE", options)
        run = trainer.Trainer(task, trainer.make_mesh())
        state, sharded = run.init(jax.random.key(1), trainer.FAST_COMPILE), run.shard(batch)
        for _ in range(10):
            state, _ = run.train_step(state, sharded, kd)
        return jax.tree.leaves(state.params), np.asarray(run.predict(state, sharded))

    assert trainer.step_compiler_options(trainer.make_mesh()) == trainer.STEP_COMPILE != {}
    (params, out), (params_default, out_default) = train(trainer.STEP_COMPILE), train({})
    for a, b in zip(params, params_default, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out, out_default, rtol=1e-5, atol=1e-6)


def test_max_pool_matches_flax_max_pool_on_odd_edges():
    x = jax.random.normal(jax.random.key(5), (2, 7, 6, 5, 3))
    want = nnx.max_pool(x, window_shape=(2, 2, 2), strides=(2, 2, 2), padding="VALID")
    np.testing.assert_array_equal(max_pool_2x2x2(x), want)
