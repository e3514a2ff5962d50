"""Modality fusion (the paper's §3.2.4): vision and IMU joint estimates → one estimate.

The paper fuses "with a further fully connected layer ... of 64 units". We read that as one hidden
layer of 64 ReLU units on the concatenated estimates, followed by a linear read-out to the 3·J
output coordinates (a 64-unit layer cannot itself emit 3·J = 78 numbers). The naive average of the
two streams, the paper's stated alternative, is kept as `average_fusion` for the baseline.

The streams' reliability differs by joint (IMUs measure the limbs' orientations, the volume sees
the body's extent), and a layer of 64 ReLUs on the raw coordinates can weight one stream per
joint only by spending two units per coordinate. So ``gate="per_joint"`` (ours) adds what it
lacks: a learned weight per joint and axis between the two streams, starting at ½ (the
average), under the same residual layer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from tcjax.models._checks import check_joints


def average_fusion(vision_BxJx3: jax.Array, imu_BxJx3: jax.Array) -> jax.Array:
    """The naive baseline: the mean of the two streams' joint estimates (metres), BxJx3."""
    num_joints = check_joints("vision_BxJx3", vision_BxJx3)
    check_joints("imu_BxJx3", imu_BxJx3, num_joints, batch=vision_BxJx3.shape[0])
    return 0.5 * (vision_BxJx3 + imu_BxJx3)


GATE_LOGIT_SCALE = 100.0
"""The gate's logit is ``GATE_LOGIT_SCALE · θ``. RMSprop and Adam move every parameter by about
the learning rate per step, whatever its scale: at the paper's fusion rate (RMSprop 1e-4) an
unscaled logit moves at most 0.2 in 2,000 steps, where choosing one stream takes about ±3, so
the gate would stay at the average. Scaled, it can reach either stream in a few hundred steps
while the layer's weights move at their own scale (tests/test_positive_controls.py trains the
gate at that rate)."""

GATES = ("none", "per_joint")
"""``Fusion``'s ``gate``: "none" (the paper's layer alone) or "per_joint" (ours)."""


class Fusion(nnx.Module):
    """Concatenate both streams' estimates → Linear(hidden) → ReLU → Linear(3·J).

    With ``residual`` the read-out (zero-initialised) corrects a base estimate instead of
    producing the joints: the layer starts as the base and learns where it is wrong. The base
    is the naive average of the streams, or with ``gate="per_joint"`` the mix
    ``w ⊙ vision + (1 − w) ⊙ imu`` with ``w = sigmoid(θ)``, one θ per joint and axis, starting
    at 0 (so the base starts as the average). The paper says neither; residual is the default.

    Args:
      num_joints: J, the joints of each estimate and of the output.
      hidden_size: the fusion layer's width (64 in the paper).
      residual: read out a correction to the base, not the joints.
      gate: ``GATES``: "none" (the base is the average) or "per_joint" (a learned mix).
      rngs: parameter initialisation.
    """

    def __init__(self, num_joints: int, *, hidden_size: int = 64, residual: bool = True,
                 gate: str = "none", rngs: nnx.Rngs):
        if gate not in GATES:
            raise ValueError(f"gate: expected one of {GATES}, got {gate!r}")
        if gate != "none" and not residual:
            raise ValueError("gate: a gated base needs residual=True (it is what the read-out "
                             "corrects)")
        self.num_joints = num_joints
        self.residual = residual
        self.hidden = nnx.Linear(2 * 3 * num_joints, hidden_size, rngs=rngs)
        init = nnx.initializers.zeros_init() if residual else nnx.initializers.lecun_normal()
        self.readout = nnx.Linear(hidden_size, 3 * num_joints, kernel_init=init, rngs=rngs)
        self.gate_logits = (nnx.Param(jnp.zeros((num_joints, 3))) if gate == "per_joint"
                            else None)

    def __call__(self, vision_BxJx3: jax.Array, imu_BxJx3: jax.Array) -> jax.Array:
        """Fused joints_BxJx3 (metres) from the vision and IMU streams' BxJx3 estimates."""
        check_joints("vision_BxJx3", vision_BxJx3, self.num_joints)
        check_joints("imu_BxJx3", imu_BxJx3, self.num_joints, batch=vision_BxJx3.shape[0])
        batch = vision_BxJx3.shape[0]
        both_BxF = jnp.concatenate(
            [vision_BxJx3.reshape(batch, -1), imu_BxJx3.reshape(batch, -1)], axis=-1)
        hidden_BxH = jax.nn.relu(self.hidden(both_BxF))
        out_BxJx3 = self.readout(hidden_BxH).reshape(batch, self.num_joints, 3)
        if self.residual:
            out_BxJx3 = out_BxJx3 + self.base(vision_BxJx3, imu_BxJx3)
        return out_BxJx3

    def base(self, vision_BxJx3: jax.Array, imu_BxJx3: jax.Array) -> jax.Array:
        """What the residual read-out corrects: the average, or the learned per-joint mix."""
        if self.gate_logits is None:
            return average_fusion(vision_BxJx3, imu_BxJx3)
        w_Jx3 = jax.nn.sigmoid(GATE_LOGIT_SCALE * self.gate_logits[...])
        return w_Jx3 * vision_BxJx3 + (1.0 - w_Jx3) * imu_BxJx3
