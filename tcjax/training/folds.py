"""Which training frames validate, and which cross-fitting fold each of the others is in.

Both are decided by whole takes (a take is one subject's one sequence, ``"s1/acting2"``), because
neighbouring frames of a take are nearly equal: a model scored or fed on frames of a take it
trained on sees data cleaner than any test take.

Validation (``data.val_rule``):

  takes   the takes named in ``data.val_takes`` are held out whole; a name is a take
          (``"s2/freestyle2"``) or a sequence (``"acting2"``: that sequence of every training
          subject). Checkpoint selection sees these takes and nothing else.
  tail    the last ``data.val_fraction`` of every training take, for the ablation: its
          validation frames sit next to frames it trains on, so they flatter the checkpoint.

Cross-fitting (``data.folds`` = K): the training takes that do not validate are dealt, in order
of (subject, sequence), to folds 0, 1, …, K−1, 0, 1, … so that every fold mixes subjects and
kinds of motion. A stage whose stream a later stage reads is trained K more times, each time
without one fold, and the stream on the training takes is each fold's prediction by the model
that did not train on it (``out-of-fold``). K = 0 turns this off (the later stage then trains on
in-sample predictions).

A fold run's length (``data.fold_steps``): ``same_epochs`` trains it for (K−1)/K of its stage's
``num_steps``, as many passes over its (K−1)/K of the takes as the full run makes over all of
them; ``same_steps`` for all of them (K/(K−1) times the passes: slower, and a fold model that
has seen its data more often than the model used at test time).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tcjax.data.input import FrameIndex, holdout_mask

VAL_RULES = ("takes", "tail")
FOLD_STEPS = ("same_epochs", "same_steps")
NOT_IN_A_FOLD = -1
"""The fold id of a validation row."""


def take_labels(index: FrameIndex) -> np.ndarray:
    """``(N,)`` str: each row's take, ``"s<subject>/<sequence>"``."""
    pairs = zip(index.subject, index.sequence, strict=True)
    return np.array([f"s{int(s)}/{q}" for s, q in pairs], dtype=str)


def _named_takes(labels: Sequence[str], names: Sequence[str]) -> set[str]:
    """The takes among ``labels`` that ``names`` (takes or bare sequences) select; ValueError
    naming any name that selects none."""
    chosen: set[str] = set()
    for name in names:
        hits = {t for t in labels if t == name or ("/" not in name and t.split("/")[1] == name)}
        if not hits:
            raise ValueError(f"data.val_takes: {name!r} is not a training take; the training "
                             f"split has {sorted(labels)}")
        chosen |= hits
    return chosen


def validation_mask(index: FrameIndex, num_frames: np.ndarray, rule: str,
                    takes: Sequence[str] = (), fraction: float = 0.0) -> np.ndarray:
    """Bool ``(N,)``: the training split's rows that validate, by ``rule`` (module docstring).

    Raises ValueError for an unknown rule, a name in ``takes`` that is no training take, or a
    rule that leaves no training or no validation take (frame, for ``tail``).
    """
    if rule == "takes":
        if isinstance(takes, str) or not takes:
            raise ValueError(f"data.val_takes: expected a non-empty tuple of takes or sequences "
                             f"for val_rule='takes', got {takes!r}")
        labels = take_labels(index)
        held = _named_takes(sorted(set(labels)), takes)
        mask = np.isin(labels, sorted(held))
    elif rule == "tail":
        mask = holdout_mask(index, num_frames, fraction)
    else:
        raise ValueError(f"data.val_rule: expected one of {VAL_RULES}, got {rule!r}")
    if not mask.any() or mask.all():
        missing = "training" if mask.all() else "validation"
        raise ValueError(f"data.val_rule={rule!r} leaves no {missing} frames")
    return mask


def fold_ids(index: FrameIndex, held_out: np.ndarray, num_folds: int) -> np.ndarray:
    """Int ``(N,)``: each training row's fold in ``0 … num_folds−1``, ``NOT_IN_A_FOLD`` for the
    ``held_out`` (validation) rows; all ``NOT_IN_A_FOLD`` when ``num_folds`` is 0.

    A take's rows share its fold (``tail`` validation: its training rows). Raises ValueError when
    there are fewer training takes than folds, or ``num_folds`` is 1 or negative.
    """
    if num_folds == 0:
        return np.full(len(index), NOT_IN_A_FOLD)
    if num_folds < 2:
        raise ValueError(f"data.folds: expected 0 (no cross-fitting) or at least 2, got "
                         f"{num_folds}")
    labels = take_labels(index)
    training = np.asarray(~held_out)
    takes = sorted(set(labels[training]), key=lambda t: (int(t[1:].split("/")[0]), t))
    if len(takes) < num_folds:
        raise ValueError(f"data.folds={num_folds}: only {len(takes)} training takes to deal "
                         "into folds")
    fold_of = {take: i % num_folds for i, take in enumerate(takes)}
    ids = np.array([fold_of.get(t, NOT_IN_A_FOLD) for t in labels])
    ids[~training] = NOT_IN_A_FOLD
    return ids


def fold_num_steps(num_steps: int, num_folds: int, rule: str) -> int:
    """Training steps of one fold run of a stage trained ``num_steps`` on all its takes, by
    ``rule`` (a :data:`FOLD_STEPS` name): ``same_epochs``, ⌈num_steps·(K−1)/K⌉; ``same_steps``,
    num_steps."""
    if rule not in FOLD_STEPS:
        raise ValueError(f"data.fold_steps: expected one of {FOLD_STEPS}, got {rule!r}")
    if num_folds < 2:
        raise ValueError(f"num_folds: expected at least 2 for a fold run, got {num_folds}")
    if rule == "same_steps":
        return num_steps
    return -(-num_steps * (num_folds - 1) // num_folds)
