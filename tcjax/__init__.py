"""tcjax: Total Capture (Trumble et al., BMVC 2017) in JAX.

3-D human pose from multi-view video fused with body-worn IMUs.
"""

__version__ = "0.1.0"
