"""Modality fusion (the paper's §3.2.4): vision and IMU joint estimates → one estimate.

The paper fuses "with a further fully connected layer ... of 64 units". We read that as one hidden
layer of 64 ReLU units on the concatenated estimates, followed by a linear read-out to the 3·J
output coordinates (a 64-unit layer cannot itself emit 3·J = 78 numbers). The naive average of the
two streams, the paper's stated alternative, is kept as `average_fusion` for the baseline.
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


class Fusion(nnx.Module):
    """Concatenate both streams' estimates → Linear(hidden) → ReLU → Linear(3·J).

    With ``residual`` the read-out (zero-initialised) corrects the naive average instead of
    producing the joints: the layer starts as the paper's baseline and learns where one stream
    should be trusted more. The paper does not say; residual is the default.

    Args:
      num_joints: J, the joints of each estimate and of the output.
      hidden_size: the fusion layer's width (64 in the paper).
      residual: read out a correction to the average of the streams, not the joints.
      rngs: parameter initialisation.
    """

    def __init__(self, num_joints: int, *, hidden_size: int = 64, residual: bool = True,
                 rngs: nnx.Rngs):
        self.num_joints = num_joints
        self.residual = residual
        self.hidden = nnx.Linear(2 * 3 * num_joints, hidden_size, rngs=rngs)
        init = nnx.initializers.zeros_init() if residual else nnx.initializers.lecun_normal()
        self.readout = nnx.Linear(hidden_size, 3 * num_joints, kernel_init=init, rngs=rngs)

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
            out_BxJx3 = out_BxJx3 + average_fusion(vision_BxJx3, imu_BxJx3)
        return out_BxJx3
