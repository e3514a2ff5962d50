"""The PVH ConvNet's training step in tcjax against the PyTorch peer, same command, same machine.

    python -m benchmarks.convnet_bench [--batch 8] [--steps 10] [--rounds 3]
        [--conv-impl winograd] [--compare xla,gemm] [--no-torch] [--out results/bench.json]

The step is the reference's (../shared/reference/torch_pvh_cnn.py): the paper's Table 1 net at
J = 26 on 30³ uniform-random volumes, dropout on, L2 loss summed over coordinates and averaged
over the batch, RMSprop at 1e-3, parameters and optimiser state donated as in training. Timing is
the reference's too: a mean over ``--steps`` steps after ``--warmup`` steps (which include the
compile). The PyTorch peer runs as a subprocess in its own venv (``.venv-torch``, torch==2.13.0),
with ``--threads`` intra-op threads, interleaved with the JAX timings for ``--rounds`` rounds so
both see the same load on a shared machine; each framework's best round is reported, and every
round's ratio beside it. The forward pass (train mode, no gradient) and the forward + backward
(value_and_grad) of the main variant are timed as well, to show where the time goes. Writes the
``convnet`` section of results/bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from benchmarks.common import BENCH_JSON, update_bench_json
from tcjax import models
from tcjax.models import conv3d

REPO = Path(__file__).resolve().parents[1]
TORCH_REFERENCE = REPO.parent / "shared" / "reference" / "torch_pvh_cnn.py"
TORCH_PYTHON = REPO / ".venv-torch" / "bin" / "python"


def l2_loss(pred_BxJx3: jax.Array, target_BxJx3: jax.Array) -> jax.Array:
    """The reference's loss: squared error summed over the 3·J coordinates, mean over the batch."""
    return jnp.mean(jnp.sum((pred_BxJx3 - target_BxJx3) ** 2, axis=(1, 2)))


class ConvNetStep:
    """The jitted training step of one PVHNet variant, with its state and a fixed batch."""

    def __init__(self, conv_impl: str, batch: int, size: int, joints: int, seed: int = 0):
        init_key, data_key, self.loop_key = jax.random.split(jax.random.key(seed), 3)
        net = models.PVHNet(joints, volume_size=size, conv_impl=conv_impl,
                            rngs=nnx.Rngs(params=init_key))
        graphdef, self.params = nnx.split(net)
        optimizer = optax.rmsprop(1e-3)
        self.opt_state = optimizer.init(self.params)
        kx, ky = jax.random.split(data_key)
        self.volume = jax.random.uniform(kx, (batch, size, size, size, 1))
        self.target = jax.random.normal(ky, (batch, joints, 3))
        self.step_count = 0

        def loss_fn(params, volume, target, key):
            pred = nnx.merge(graphdef, params)(volume, rngs=nnx.Rngs(dropout=key))
            return l2_loss(pred, target)

        def train_step(params, opt_state, volume, target, key):
            loss, grads = jax.value_and_grad(loss_fn)(params, volume, target, key)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return optax.apply_updates(params, updates), opt_state, loss

        self._train_step = jax.jit(train_step, donate_argnums=(0, 1))
        self._forward = jax.jit(lambda p, v, k: nnx.merge(graphdef, p)(
            v, rngs=nnx.Rngs(dropout=k)))
        self._forward_backward = jax.jit(jax.value_and_grad(loss_fn))

    def step(self) -> None:
        """One training step, blocking until it is done."""
        key = jax.random.fold_in(self.loop_key, self.step_count)
        self.params, self.opt_state, loss = self._train_step(
            self.params, self.opt_state, self.volume, self.target, key)
        self.step_count += 1
        loss.block_until_ready()

    def forward(self) -> None:
        self._forward(self.params, self.volume, self.loop_key).block_until_ready()

    def forward_backward(self) -> None:
        jax.block_until_ready(self._forward_backward(self.params, self.volume, self.target,
                                                     self.loop_key))


def mean_seconds(fn: Callable[[], None], steps: int) -> float:
    """Mean wall-clock seconds per call over ``steps`` consecutive calls (the reference's way)."""
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps


def run_torch(batch: int, size: int, joints: int, threads: int, steps: int, warmup: int
              ) -> dict[str, Any] | str:
    """The reference's JSON line, or the reason it could not run."""
    if not TORCH_PYTHON.exists():
        return f"no PyTorch venv at {TORCH_PYTHON}"
    if not TORCH_REFERENCE.exists():
        return f"no reference at {TORCH_REFERENCE}"
    cmd = [str(TORCH_PYTHON), str(TORCH_REFERENCE), "--batch", str(batch), "--size", str(size),
           "--joints", str(joints), "--threads", str(threads), "--steps", str(steps),
           "--warmup", str(warmup)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return f"reference failed ({done.returncode}): {done.stderr.strip()[-500:]}"
    return json.loads(done.stdout.strip().splitlines()[-1])


def torch_version() -> str | None:
    if not TORCH_PYTHON.exists():
        return None
    done = subprocess.run([str(TORCH_PYTHON), "-c", "import torch; print(torch.__version__)"],
                          capture_output=True, text=True, check=False)
    return done.stdout.strip() or None


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--size", type=int, default=30)
    ap.add_argument("--joints", type=int, default=26)
    ap.add_argument("--steps", type=int, default=10, help="timed steps per round")
    ap.add_argument("--warmup", type=int, default=2, help="untimed steps first (compile)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                    help="PyTorch intra-op threads (XLA uses every core)")
    ap.add_argument("--conv-impl", default="winograd", choices=conv3d.CONV_IMPLS)
    ap.add_argument("--compare", default="",
                    help="other conv impls to time alongside, comma-separated (e.g. xla,gemm)")
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--out", default=BENCH_JSON)
    args = ap.parse_args(argv)

    impls = [args.conv_impl] + [i for i in args.compare.split(",") if i and i != args.conv_impl]
    load_before = os.getloadavg()[0]
    variants: dict[str, ConvNetStep] = {}
    compile_s: dict[str, float] = {}
    for impl in impls:
        start = time.perf_counter()
        variants[impl] = ConvNetStep(impl, args.batch, args.size, args.joints)
        for _ in range(args.warmup):
            variants[impl].step()
        compile_s[impl] = time.perf_counter() - start
        print(f"{impl}: built, compiled and warmed up in {compile_s[impl]:.1f} s", flush=True)
    main_step = variants[args.conv_impl]
    main_step.forward()
    main_step.forward_backward()

    rounds: list[dict[str, Any]] = []
    torch_note = None
    for r in range(args.rounds):
        entry: dict[str, Any] = {}
        for impl, variant in variants.items():
            entry[impl] = args.batch / mean_seconds(variant.step, args.steps)
        entry["forward_ms"] = 1e3 * mean_seconds(main_step.forward, args.steps)
        entry["forward_backward_ms"] = 1e3 * mean_seconds(main_step.forward_backward, args.steps)
        if not args.no_torch and torch_note is None:
            peer = run_torch(args.batch, args.size, args.joints, args.threads, args.steps,
                             args.warmup)
            if isinstance(peer, str):
                torch_note = peer
            else:
                entry["torch"] = peer["samples_per_s"]
                entry["ratio"] = entry[args.conv_impl] / peer["samples_per_s"]
        rounds.append({k: round(v, 3) for k, v in entry.items()})
        print(f"round {r + 1}: " + json.dumps(rounds[-1]), flush=True)

    best = {impl: max(r[impl] for r in rounds) for impl in impls}
    jax_sps = best[args.conv_impl]
    values: dict[str, Any] = {
        "jax_samples_per_s": jax_sps,
        "jax_ms_per_step": round(1e3 * args.batch / jax_sps, 1),
        "jax_forward_ms": min(r["forward_ms"] for r in rounds),
        "jax_forward_backward_ms": min(r["forward_backward_ms"] for r in rounds),
        "conv_impl": args.conv_impl,
        "variants_samples_per_s": best,
        "compile_and_warmup_s": {k: round(v, 1) for k, v in compile_s.items()},
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "batch": args.batch, "size": args.size, "joints": args.joints,
        "steps": args.steps, "warmup": args.warmup, "rounds": rounds,
        "cpu_count": os.cpu_count(), "torch_threads": args.threads,
        "load_avg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "jax_version": jax.__version__, "device": jax.devices()[0].device_kind,
        "command": " ".join([os.path.basename(sys.executable), "-m", "benchmarks.convnet_bench",
                             *(argv if argv is not None else sys.argv[1:])]),
    }
    if any("torch" in r for r in rounds):
        torch_sps = max(r["torch"] for r in rounds if "torch" in r)
        values.update(torch_samples_per_s=torch_sps, ratio=round(jax_sps / torch_sps, 3),
                      ratio_per_round=[r["ratio"] for r in rounds if "ratio" in r],
                      torch_version=torch_version())
    elif torch_note or args.no_torch:
        values["torch_note"] = torch_note or "skipped (--no-torch)"
    update_bench_json("convnet", values, args.out)
    print(json.dumps({k: values[k] for k in ("jax_samples_per_s", "torch_samples_per_s", "ratio")
                      if k in values}))
    return values


if __name__ == "__main__":
    main()
