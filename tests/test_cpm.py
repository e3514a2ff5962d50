"""tcjax.models.cpm: shapes at the demo and paper sizes, the paper's parameter count, learning."""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from tcjax.models import CPM, cpm
from tcjax.streams import heatmaps

# tcjax.training.trainer.FAST_COMPILE (XLA without its backend optimisations, for code run once or
# twice) and STEP_COMPILE (LLVM's O1, what the trainer compiles its steps with on CPU), spelled
# out: importing the trainer costs this file 1.3 s.
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
STEP_COMPILE = {"xla_backend_optimization_level": 1}

# DEMO_SIZE shrunk further for a training test of seconds: 2 stages, stride 4, widths 16.
TINY = dict(num_stages=2, trunk_features=(16, 16), trunk_kernels=(5, 5), image_features=16,
            image_kernel=3, stage1_features=(32,), stage1_kernels=(3,),
            stage_features=(16, 16), stage_kernels=(5, 1), pool_window=2, centre_sigma_px=None)


def _init(num_joints: int, seed: int = 0, **kwargs) -> CPM:
    """A CPM initialised under one jit compiled without XLA's optimisations: eager
    initialisation dispatches (and compiles) every kernel's sampler on its own, 8 CPU-seconds
    for DEMO_SIZE against 3."""
    def make(key):
        return CPM(num_joints, **kwargs, rngs=nnx.Rngs(key))
    graphdef = nnx.graphdef(nnx.eval_shape(lambda: make(jax.random.key(seed))))
    key = jax.random.key(seed)
    init = jax.jit(lambda k: nnx.state(make(k))).lower(key).compile(FAST_COMPILE)
    return nnx.merge(graphdef, init(key))


def _params(module: nnx.Module) -> int:
    return sum(int(np.prod(p.shape)) for p in jax.tree.leaves(nnx.state(module, nnx.Param)))


def _run(model: CPM, crops: jax.Array) -> jax.Array:
    """The model's beliefs, jitted (run once: compiled without XLA's optimisations)."""
    graphdef, state = nnx.split(model)
    forward = jax.jit(lambda s, x: nnx.merge(graphdef, s)(x))
    return forward.lower(state, crops).compile(FAST_COMPILE)(state, crops)


def _shape(model: CPM, crops_shape: tuple[int, ...]) -> tuple[int, ...]:
    """The beliefs' shape, traced without computing anything."""
    graphdef, state = nnx.split(model)
    crops = jax.ShapeDtypeStruct(crops_shape, jnp.float32)
    return jax.eval_shape(lambda s, x: nnx.merge(graphdef, s)(x), state, crops).shape


def test_demo_size_shapes_and_stride():
    model = _init(21, **cpm.DEMO_SIZE)
    assert model.stride == 4
    crops = jax.random.uniform(jax.random.key(0), (2, cpm.DEMO_CROP_SIZE, cpm.DEMO_CROP_SIZE, 3))
    beliefs = _run(model, crops)
    assert beliefs.shape == (2, 3, 16, 16, 22) and beliefs.dtype == jnp.float32
    assert bool(jnp.isfinite(beliefs).all())
    # Later stages see the previous stage's beliefs: their outputs differ from stage 1's.
    assert float(jnp.abs(beliefs[:, 1] - beliefs[:, 0]).max()) > 1e-3


def test_paper_size_shapes_and_parameter_count_from_wei_et_al_fig_2():
    """Counted from the layer table as Caffe's layers do (k²·c_in·c_out + c_out), J = 21."""
    k = 22                                                       # J + background
    image = [(9, 3, 128), (9, 128, 128), (9, 128, 128), (5, 128, 32)]
    stage1 = [(9, 32, 512), (1, 512, 512), (1, 512, k)]
    later = [(11, 32 + k + 1, 128), (11, 128, 128), (11, 128, 128), (1, 128, 128), (1, 128, k)]
    expected = (2 * sum(e * e * i * o + o for e, i, o in image)
                + sum(e * e * i * o + o for e, i, o in stage1)
                + 5 * sum(e * e * i * o + o for e, i, o in later))
    model = nnx.eval_shape(lambda: CPM(21, **cpm.PAPER_SIZE, rngs=nnx.Rngs(0)))
    assert _params(model) == expected == 31_360_324
    assert model.stride == 8
    assert _shape(model, (1, cpm.PAPER_CROP_SIZE, cpm.PAPER_CROP_SIZE, 3)) == (1, 6, 46, 46, 22)


def test_centre_map_and_wei_et_al_s_3x3_pools():
    model = nnx.eval_shape(lambda: CPM(2, **{**TINY, "num_stages": 3, "pool_window": 3,
                                             "centre_sigma_px": 5.0}, rngs=nnx.Rngs(1)))
    # The centre map is one more input channel of every later stage's first conv.
    assert model.stages[0].convs[0].kernel.shape == (5, 5, 16 + 3 + 1, 16)
    assert _shape(model, (1, 32, 32, 3)) == (1, 3, 8, 8, 3)
    centre = np.asarray(model._centre_map((1, 32, 32, 3)))[0, ..., 0]
    assert centre.shape == (8, 8)
    np.testing.assert_allclose(centre, centre[::-1, ::-1], rtol=1e-6)   # centred on the crop
    np.testing.assert_allclose(centre[3, 3], np.exp(-2 * 2.0 ** 2 / (2 * 5.0 ** 2)), rtol=1e-6)
    x = jax.random.normal(jax.random.key(0), (2, 6, 10, 4))
    np.testing.assert_array_equal(cpm.max_pool_2x2(x), nnx.max_pool(x, (2, 2), strides=(2, 2)))
    # Caffe's 3×3 stride-2 ceil-mode pool: the last window hangs over the edge by one.
    pooled = np.asarray(cpm.max_pool_3x3(x))
    assert pooled.shape == (2, 3, 5, 4)
    np.testing.assert_array_equal(pooled[:, -1, -1], np.asarray(x)[:, 4:, 8:].max(axis=(1, 2)))
    np.testing.assert_array_equal(pooled[:, 0, 0], np.asarray(x)[:, :3, :3].max(axis=(1, 2)))


def test_one_stage_and_sizes_are_copies():
    model = nnx.eval_shape(lambda: CPM(3, **{**TINY, "num_stages": 1}, rngs=nnx.Rngs(0)))
    assert not hasattr(model, "image2") and len(model.stages) == 0
    assert _shape(model, (1, 16, 16, 3)) == (1, 1, 4, 4, 4)
    sizes = cpm.sizes()
    sizes["paper"]["num_stages"] = 1
    assert cpm.PAPER_SIZE["num_stages"] == 6 and set(sizes) == {"paper", "demo"}


@pytest.mark.parametrize("kwargs, match", [
    (dict(trunk_kernels=(5,)), "trunk_kernels"),
    (dict(stage_kernels=(4, 1)), "odd"),
    (dict(pool_window=4), "pool_window"),
    (dict(num_stages=0), "num_stages"),
])
def test_bad_configurations_name_their_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        nnx.eval_shape(lambda: CPM(3, **{**TINY, **kwargs}, rngs=nnx.Rngs(0)))


def test_bad_crops_name_their_argument():
    model = nnx.eval_shape(lambda: CPM(3, **TINY, rngs=nnx.Rngs(0)))
    for bad in (jnp.zeros((1, 30, 32, 3)), jnp.zeros((1, 32, 32, 1)), jnp.zeros((1, 32, 32, 3),
                                                                               jnp.uint8)):
        with pytest.raises(ValueError, match="crops_BxSxSx3"):
            model(bad)


# --- a small CPM learns ----------------------------------------------------------------------

S, J, B, STRIDE, SIGMA_PX = 32, 3, 16, 4, 2.0


def _disc_crops(key: jax.Array, batch: int = B) -> tuple[jax.Array, jax.Array]:
    """Noisy crops with joint j a bright radius-2 disc in colour channel j, and its (u, v)."""
    k_uv, k_noise = jax.random.split(key)
    uv_BxJx2 = jax.random.uniform(k_uv, (batch, J, 2), minval=3.0, maxval=S - 4.0)
    g = jnp.arange(S, dtype=jnp.float32)
    d_BxJxSxS = jnp.hypot(g - uv_BxJx2[..., 0, None, None],
                          g[:, None] - uv_BxJx2[..., 1, None, None])
    discs_BxSxSxJ = jnp.moveaxis(jnp.clip(2.5 - d_BxJxSxS, 0.0, 1.0), 1, -1)  # anti-aliased
    crops = 0.2 * jax.random.uniform(k_noise, (batch, S, S, 3)) + 0.8 * discs_BxSxSxJ
    return crops, uv_BxJx2


def test_a_small_cpm_learns_to_find_discs():
    """200 Adam steps (lr 3e-3, batch 16, seeds fixed) on fresh random crops, 32², 3 joints.

    Measured on 64 held-out crops: the last stage's decoded joints are 12.6 px off before,
    1.6 px after (median 0.7 px; the cells are 4 px), where always answering the crop's centre
    is 9.3 px off; the loss falls 163 → 3.1. About 10 CPU-seconds, 3 of them compiling the step
    (with the trainer's STEP_COMPILE; XLA's defaults take 2 s longer and train the same); 150
    steps leave 3.8 px, batch 8 ~8 px, and a learning rate of 6e-3 or 1e-2 over 100 or 120
    steps 8 px.
    """
    model = _init(J, **TINY)
    graphdef, params = nnx.split(model)
    optimizer = optax.adam(3e-3)

    @functools.partial(jax.jit, compiler_options=STEP_COMPILE)
    @functools.partial(chex.assert_max_traces, n=1)   # one compile for every step
    def train_step(params, opt_state, key):
        crops, uv = _disc_crops(key)
        targets = heatmaps.gaussian_targets(uv, jnp.ones((B, J), bool), S // STRIDE, STRIDE,
                                            SIGMA_PX)
        loss, grads = jax.value_and_grad(
            lambda p: heatmaps.intermediate_loss(nnx.merge(graphdef, p)(crops), targets))(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    def errors_px(params, key):   # on 64 fresh crops: the mean, the median, the centre's mean
        crops, uv = _disc_crops(key, 64)
        decoded = heatmaps.decode(nnx.merge(graphdef, params)(crops)[:, -1], STRIDE)
        errors = jnp.linalg.norm(decoded[..., :2] - uv, axis=-1)
        return errors.mean(), jnp.median(errors), jnp.linalg.norm((S - 1) / 2 - uv, axis=-1).mean()

    eval_key = jax.random.key(1_000)
    errors_px = jax.jit(errors_px).lower(params, eval_key).compile(FAST_COMPILE)
    before, _, centre_guess = map(float, errors_px(params, eval_key))
    opt_state, losses = jax.jit(optimizer.init)(params), []
    for i in range(200):
        params, opt_state, loss = train_step(params, opt_state, jax.random.key(i))
        losses.append(float(loss))
    after, after_median, _ = map(float, errors_px(params, eval_key))
    print(f"loss {losses[0]:.1f} -> {losses[-1]:.2f}; mean error {before:.2f} -> {after:.2f} px "
          f"(median {after_median:.2f}); the crop's centre {centre_guess:.2f} px")
    assert losses[-1] < 0.1 * losses[0]
    assert before > centre_guess > 7.0
    assert after < 0.3 * centre_guess and after_median < 1.5
