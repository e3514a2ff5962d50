"""Benchmarks run beside their baselines (``make bench``); results go to results/bench.json."""
