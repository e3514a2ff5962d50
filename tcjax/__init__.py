"""tcjax: Total Capture (Trumble et al., BMVC 2017) in JAX — 3-D pose from multi-view video and IMUs."""

__version__ = "0.1.0"
