"""What each stage trains on and predicts from: the records of its :class:`Source`, per split.

A stage's ``source`` (tcjax.training.stages) says what one of its records is, and so how they
are made, which frames have one, and whether the crops dataset must be opened:

  volume   the dataset's example of the frame, its volume read through
           ``tcjax.data.input.VolumeRecord``; every frame has one.
  windows  the look-back window of the streams the stage reads, ending at the frame
           (``tcjax.data.input.WindowSource``); in the training split a validation frame
           never looks back into training frames. Every frame has one (a window of a lost IMU
           frame holds NaN, and training leaves it out).
  crops    the crops dataset's (``config.cpm.dataset``) example of the frame, matched by
           (subject, take, frame): one record per view for training
           (``tcjax.data.input.CropViewSource``), one per frame with all its views for
           evaluation (``CropFrameSource``). Frames the crops dataset lacks have none. A pass
           over frames of all views also yields each view's detections (tcjax.training.views).

:class:`Feed` holds what the records are made from: per split the dataset's source, its frame
cache (tcjax.data.input.FrameArrays) and, when a selected stage reads crops, the crops dataset's
source and each frame's row in it.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tcjax.data import input as tcinput
from tcjax.training import distributed


class Source(enum.StrEnum):
    """What a stage's records are (module docstring)."""

    VOLUME = "volume"
    WINDOWS = "windows"
    CROPS = "crops"

    @property
    def needs_crops(self) -> bool:
        """Whether the crops dataset must be opened for it."""
        return self is Source.CROPS

    @property
    def has_views(self) -> bool:
        """Whether an evaluation record holds a frame's views, so that predicting from it
        also gives each view's detections (tcjax.training.views)."""
        return self is Source.CROPS

    @property
    def operations(self) -> tuple[Any, ...]:
        """The grain operations that turn its records into batch rows."""
        return (tcinput.VolumeRecord(),) if self is Source.VOLUME else ()

    def records(self, feed: Feed, split: str, rows: np.ndarray | None, *, look_back: int,
                arrays: Sequence[tcinput.NpyArray] = (), training: bool = False
                ) -> Sequence[Any]:
        """Its records on ``split`` for the frames ``rows`` (all when None): ``look_back`` and
        ``arrays`` (the streams read on ``split``) make the windows; ``training`` asks for the
        records a training step takes (crops: one per view)."""
        return _RECORDS[self](feed, split, rows, look_back, arrays, training)

    def has_record(self, feed: Feed, split: str) -> np.ndarray:
        """Bool ``(N,)``: the frames of ``split`` that have a record."""
        if self is Source.CROPS:
            return feed.has_crops(split)
        return np.ones(len(feed.frames[split]), bool)


def _volume_records(feed: Feed, split: str, rows: np.ndarray | None, look_back: int,
                    arrays: Sequence[tcinput.NpyArray], training: bool) -> Sequence[Any]:
    del look_back, arrays, training
    source = feed.sources[split]
    return source if rows is None else tcinput.SubsetSource(source, rows)


def _window_records(feed: Feed, split: str, rows: np.ndarray | None, look_back: int,
                    arrays: Sequence[tcinput.NpyArray], training: bool) -> Sequence[Any]:
    del training
    windows = feed.windows(split, look_back)
    return tcinput.WindowSource(feed.frames[split], arrays,
                                windows if rows is None else windows[rows])


def _crop_records(feed: Feed, split: str, rows: np.ndarray | None, look_back: int,
                  arrays: Sequence[tcinput.NpyArray], training: bool) -> Sequence[Any]:
    del look_back, arrays
    crops = feed.crops(split)
    matched = feed.crop_rows[split] if rows is None else feed.crop_rows[split][rows]
    if training:
        return tcinput.CropViewSource(crops, matched, len(crops[0]["crops"]))
    return tcinput.CropFrameSource(crops, matched)


_RECORDS: dict[Source, Callable[..., Sequence[Any]]] = {
    Source.VOLUME: _volume_records,
    Source.WINDOWS: _window_records,
    Source.CROPS: _crop_records,
}


def cache_splits(directory: Path, sources: Mapping[str, Sequence[Any]], *, batch_size: int,
                 worker_count: int, what: str) -> dict[str, tcinput.FrameArrays]:
    """Each split's frame cache ``<directory>/<split>/`` (tcjax.data.input.cache_frames),
    written by the primary process (``what`` names the step in its logs) where missing."""
    frames = {s: tcinput.FrameArrays(directory / s) for s in sources}

    def cache() -> None:
        for split, source in sources.items():
            tcinput.cache_frames(source, frames[split], batch_size=batch_size,
                                 worker_count=worker_count)

    distributed.on_primary(what, cache)
    return frames


class Feed:
    """One workdir's splits, as the records of every source are made from them.

    Args:
      sources: split → the dataset's random-access source.
      frames: split → its frame cache (the same splits).
      train_split: the training split; ``held_out`` ``(N,)`` bool, its validation rows, which
        never look back into its training rows.
      crop_sources: split → the crops dataset's source, when a selected stage reads crops;
        ``crop_frames`` their frame caches, matched to ``frames`` by (subject, take, frame).
      crops_name: the crops dataset's name, for the error when it was not opened.
    """

    def __init__(self, sources: Mapping[str, Sequence[Any]],
                 frames: Mapping[str, tcinput.FrameArrays], train_split: str,
                 held_out: np.ndarray, crop_sources: Mapping[str, Sequence[Any]] | None = None,
                 crop_frames: Mapping[str, tcinput.FrameArrays] | None = None,
                 crops_name: str = "the crops dataset"):
        self.sources = dict(sources)
        self.frames = dict(frames)
        self.train_split = train_split
        self.held_out = held_out
        self.crop_sources = dict(crop_sources or {})
        self.crops_name = crops_name
        # split → (N,) int64: each frame's row in the crops dataset, −1 where it has none.
        self.crop_rows = {s: tcinput.matching_rows(self.frames[s].index(), f.index())
                          for s, f in (crop_frames or {}).items()}

    def windows(self, split: str, look_back: int) -> np.ndarray:
        """``(N, look_back)`` rows of each frame's window (tcjax.data.input.window_rows); in
        the training split validation frames never look back into training frames."""
        segments = self.held_out if split == self.train_split else None
        return tcinput.window_rows(self.frames[split].index(), look_back, segments)

    def crops(self, split: str) -> Sequence[Any]:
        """The crops dataset's source of ``split``; FileNotFoundError when it was not opened."""
        if split not in self.crop_sources:
            raise FileNotFoundError(
                f"split {split}: no crops dataset was opened, and the Tri-CPM runs read it "
                f"({self.crops_name}); select them (--stages=...,tricpm) to open it")
        return self.crop_sources[split]

    def has_crops(self, split: str) -> np.ndarray:
        """Bool ``(N,)``: the frames of ``split`` that the crops dataset holds."""
        self.crops(split)
        return self.crop_rows[split] >= 0
