"""What a workdir was made from: a fingerprint of its dataset and config, checked on every run.

A workdir's outputs read as done by their presence alone (a split's frame cache once its
``frame.npy`` exists, a run once its checkpoint reaches the step count), so a workdir pointed at
another dataset or another config would hand back the old results as the new ones.
``<workdir>/fingerprint.json`` records what made them:

  dataset  the tfds name and version (``total_capture/pvh/1.3.0``; None for an in-memory
           source), a SHA-256 of the dataset's metadata (build options, per-sequence counts),
           and per split read so far its number of examples and a SHA-256 of its first and
           last examples (which tells two builds of one builder from different captures apart);
  config   the experiment's config as JSON leaves under dotted keys, without
           :data:`RUN_CONTROL_KEYS`.

:func:`check_and_record` runs before the pipeline writes anything. A stored fingerprint that
differs is refused with every differing key, its stored and its new value, and the way out
(delete the workdir or choose another); nothing is reused and nothing is deleted.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from tcjax.training.stages import STAGES
from tcjax.util import files

FILENAME = "fingerprint.json"

RUN_CONTROL_KEYS: tuple[str, ...] = (
    "stages",                    # --stages=pvh then --stages=lstm on one workdir is the workflow
    "data.data_dir",             # where the dataset lies; the dataset itself is fingerprinted
    "data.worker_count",         # how examples are read, not which
    "data.cache_batch_size",
    "data.eval_splits",          # more splits: their predictions come from the same checkpoints
    "*.train.num_steps",         # training a finished run further resumes it
    "*.train.eval_every_steps",  # when to validate and log; batch k depends on k alone
    "*.train.log_every_steps",
    "*.train.eval_batch_size",
)
"""Config keys (fnmatch patterns) left out of the fingerprint: they say how far to train, what
to read and how to log, and a resumed run may change them without making the outputs stale."""

# Entries of a workdir that only a training run writes: their presence without a fingerprint
# means outputs of unknown origin (a sweep writes its job.log there before the run starts).
_OUTPUTS = ("cache", "predictions", "summary.json", *(stage.name for stage in STAGES))


def example_digest(example: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of one example: every key, sorted, with its dtype, shape and bytes."""
    digest = hashlib.sha256()
    for key in sorted(example):
        value = np.ascontiguousarray(np.asarray(example[key]))
        digest.update(f"{key}:{value.dtype.str}:{value.shape}:".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def _json_leaf(value: Any) -> Any:
    """A value as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(value, default=repr))


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings → ``{"a.b.c": leaf}``, leaves as JSON gives them back."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat |= _flatten(value, f"{name}.")
        else:
            flat[name] = _json_leaf(value)
    return flat


def dataset_fingerprint(sources: Mapping[str, Sequence[Any]]) -> dict[str, Any]:
    """The dataset behind ``sources`` (split → random-access source, e.g. tfds.data_source's).

    Reads two examples per split; the name, version and metadata come from the source's
    ``dataset_info`` when it has one (tfds sources do).
    """
    info = next((getattr(s, "dataset_info", None) for s in sources.values()), None)
    name = None if info is None else info.full_name
    metadata = dict(info.metadata or {}) if info is not None else {}
    splits = {}
    for split, source in sources.items():
        n = len(source)
        ends = "".join(example_digest(source[i]) for i in sorted({0, n - 1}) if n)
        splits[split] = {"num_examples": n,
                         "first_last_sha256": hashlib.sha256(ends.encode()).hexdigest()}
    return {
        "name": name,
        "metadata_sha256": hashlib.sha256(
            json.dumps(metadata, sort_keys=True, default=repr).encode()).hexdigest(),
        "splits": splits,
    }


def config_fingerprint(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The config's leaves under dotted keys, without those matching :data:`RUN_CONTROL_KEYS`."""
    flat = _flatten(config.to_dict())
    return {key: value for key, value in sorted(flat.items())
            if not any(fnmatch.fnmatchcase(key, pattern) for pattern in RUN_CONTROL_KEYS)}


def fingerprint(config: ml_collections.ConfigDict,
                sources: Mapping[str, Sequence[Any]]) -> dict[str, Any]:
    """``{"dataset": ..., "config": ...}``, the content of ``fingerprint.json``."""
    return {"dataset": dataset_fingerprint(sources), "config": config_fingerprint(config)}


def differences(stored: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """``"key: stored → new"`` for each differing dotted key (``absent`` where one lacks it).

    A split that only one side has read is no difference: runs may read more splits later.
    """
    old_flat, new_flat = _flatten(stored), _flatten(new)
    shared = set(stored.get("dataset", {}).get("splits", {})) & set(
        new.get("dataset", {}).get("splits", {}))
    lines = []
    for key in sorted(old_flat.keys() | new_flat.keys()):
        parts = key.split(".")
        if parts[:2] == ["dataset", "splits"] and parts[2] not in shared:
            continue
        old, now = old_flat.get(key, "absent"), new_flat.get(key, "absent")
        if old != now:
            lines.append(f"{key}: {json.dumps(old)} (stored) → {json.dumps(now)} (now)")
    return lines


def _merged(stored: Mapping[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    """``new`` with the splits only ``stored`` has read kept."""
    splits = {**stored.get("dataset", {}).get("splits", {}), **new["dataset"]["splits"]}
    return {**new, "dataset": {**new["dataset"], "splits": dict(sorted(splits.items()))}}


def _fresh_start(workdir: Path) -> str:
    return (f"Start afresh: delete {workdir} (rm -r {workdir}), or choose another --workdir. "
            "Nothing was changed in it.")


def check_and_record(workdir: Path, new: Mapping[str, Any]) -> None:
    """Refuses ``workdir`` unless its ``fingerprint.json`` matches ``new``; then records ``new``.

    A workdir without the file is accepted when it holds no training outputs (it may be missing
    or hold a sweep's job.log), and gets the file (creating the workdir). Raises ValueError
    naming every differing key, or, for outputs without a fingerprint, the outputs found.
    """
    path = workdir / FILENAME
    if path.exists():
        try:
            stored = json.loads(path.read_text())
        except ValueError as e:
            raise ValueError(f"{path}: unreadable ({e}). {_fresh_start(workdir)}") from e
        diffs = differences(stored, new)
        if diffs:
            raise ValueError(
                f"{workdir} was made from another dataset or config ({path}):\n  "
                + "\n  ".join(diffs)
                + "\nIts caches and checkpoints would be reused as this run's. "
                + _fresh_start(workdir))
        merged = _merged(stored, new)
        if merged == stored:
            return
    else:
        found = sorted(name for name in _OUTPUTS if (workdir / name).exists())
        if found:
            raise ValueError(
                f"{workdir} holds training outputs ({', '.join(found)}) but no {FILENAME}, so "
                "which dataset and config made them is unknown. " + _fresh_start(workdir))
        merged = dict(new)
    files.write_json(path, merged)
