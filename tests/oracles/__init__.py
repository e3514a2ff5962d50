"""Plain NumPy reference implementations (oracles) and synthetic scenes for tests and benchmarks.

Nothing here imports tcjax: an oracle that shared code with the library would share its bugs.
"""
