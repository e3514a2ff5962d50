"""The data feed: tfds data source → per-frame caches → grain loaders, look-back windows.

Everything here works on the per-frame dataset example of docs/conventions.md ("The dataset
example"), read through any random-access source (``len`` and ``[i]`` returning such dicts): the
real one is ``tfds.data_source("total_capture/pvh", split=..., data_dir=...)``.

Coordinates. Networks regress joints *relative to the frame's volume centre* (metres, world axes),
so a 30³ grid that follows the performer sees the same targets wherever the performer stands.
``targets = joints - volume_centre``; add the centre back for world metres and for MPJPE.

Caches. The temporal and fusion stages train on per-frame estimates, not on volumes. One pass
over a split stores its index (subject, sequence, frame), ground truth, volume centres and raw IMU
readings as ``.npy`` files in a cache directory (:func:`cache_frames`); each stream's estimates
are one more ``(N, J, 3)`` world-metre ``.npy`` (the IMU solve beside the cache, the networks'
in their run's directory). :class:`NpyArray` memory-maps them, so grain worker processes open
the same files instead of receiving copies.

Windows. :func:`window_rows` gives, for every frame, the rows of the ``look_back`` frames ending at
it, never crossing a segment (a sequence, or its held-out part). A frame closer than ``look_back``
to its segment's start repeats the segment's first frame, so every frame gets an estimate.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import grain
import numpy as np
import tensorflow_datasets as tfds

from tcjax.data import protocol
from tcjax.util import files

# The keys tcjax.data.input reads from every example; their shapes and dtypes are
# tcjax.data.protocol.example_spec's (the code's copy of docs/conventions.md), checked by kind
# because tfds returns scalars as Python numbers. J is the dataset's (the example's ``joints``).
_READ_KEYS = ("subject", "frame", "num_frames", "volume_centre", "volume_extent", "joints")
IMU_KEYS = ("imu_quat_wxyz", "imu_bone_wxyz", "imu_ref_wxyz", "bone_offsets")
"""What the IMU stream reads: a dataset has all of them (TotalCapture) or none (Human3.6M, whose
examples carry no IMU: only the vision stages train on it)."""
ACTION_KEYS = ("action", "subaction")
"""An action dataset's take (Human3.6M): its canonical action name and sub-action number."""


@functools.cache
def _spec(volume_size: int, num_joints: int) -> protocol.Spec:
    spec = protocol.example_spec("pvh", volume_size)
    return spec | {k: ((num_joints, 3), spec[k][1]) for k in ("joints", "bone_offsets")}


def has_imu(example: Mapping[str, Any]) -> bool:
    """Whether ``example`` carries the IMU stream's inputs (``IMU_KEYS``)."""
    return all(key in example for key in IMU_KEYS)


def check_example(example: Mapping[str, Any], *, with_volume: bool = True) -> None:
    """Raises ValueError naming the key, expected and actual shape/dtype of a malformed example.

    Checks the keys tcjax.data.input reads (and ``volume`` when ``with_volume``) against the
    dataset's
    spec: shapes exactly, dtypes by kind (integer, floating); J is the example's. The IMU keys
    are checked when the example has any of them (then it must have all), ``action`` and
    ``subaction`` likewise.
    """
    for key in ("joints", "sequence", *_READ_KEYS):
        if key not in example:
            raise ValueError(f"example: missing key {key!r}; has {sorted(example)}")
    joints_shape = np.shape(example["joints"])
    if len(joints_shape) != 2 or joints_shape[1] != 3:
        raise ValueError(f"example['joints']: expected shape (J, 3), got {joints_shape}")
    volume_size = np.shape(example["volume"])[0] if "volume" in example else 30
    spec = _spec(volume_size, joints_shape[0])
    optional = [group for group in (IMU_KEYS, ACTION_KEYS)
                if any(key in example for key in group)]
    for group in optional:
        for key in group:
            if key not in example:
                raise ValueError(f"example: has {[k for k in group if k in example]} but not "
                                 f"{key!r}: expected all of {group} or none")
    numeric = [*_READ_KEYS, *(IMU_KEYS if IMU_KEYS in optional else ()),
               *(("volume",) if with_volume else ())]
    for key in numeric:
        if key not in example:
            raise ValueError(f"example: missing key {key!r}; has {sorted(example)}")
        shape, dtype = spec[key]
        value = np.asarray(example[key])
        kind = np.uint8 if dtype == np.uint8 else np.integer if dtype.kind == "i" else np.floating
        if value.shape != shape or not np.issubdtype(value.dtype, kind):
            raise ValueError(f"example[{key!r}]: expected shape {shape} of {dtype}, "
                             f"got {value.shape} {value.dtype}")


def take_name(example: Mapping[str, Any]) -> str:
    """The example's take within its subject, as validation takes, folds and tables name it:
    its ``sequence`` ('walking2'); for an action dataset, ``'<action> <subaction>'``
    ('Directions 2'), because Human3.6M's file names for the same take differ between subjects
    ('TakingPhoto 1' / 'Photo 1', docs/human36m.md)."""
    if all(key in example for key in ACTION_KEYS):
        return f"{_as_str(example['action'])} {int(example['subaction'])}"
    return _as_str(example["sequence"])


def _as_str(value: Any) -> str:
    """tfds returns text features as bytes; in-memory sources may give str."""
    value = value.item() if isinstance(value, np.ndarray) else value
    return value.decode() if isinstance(value, bytes) else str(value)


def check_built(name: str, data_dir: str | os.PathLike) -> None:
    """Raises FileNotFoundError, saying where it looked and what it expected, unless ``data_dir``
    holds a built tfds dataset ``name`` (``total_capture/pvh``, or with ``:<version>``): a
    ``<data_dir>/<name>/<version>/dataset_info.json``. Remote paths (``gs://``) are not checked.
    """
    if "://" in str(data_dir):
        return
    builder, _, version = name.partition(":")
    root = Path(data_dir) / builder
    built = sorted(p.parent.name for p in root.glob("*/dataset_info.json"))
    if version in built or (built and not version):
        return
    if not Path(data_dir).is_dir():
        found = f"{data_dir} does not exist"
    elif not built:
        found = f"{data_dir} has no {builder}/<version>/dataset_info.json"
    else:
        found = f"{root} holds only the versions {built}"
    raise FileNotFoundError(
        f"data_dir: no built tfds dataset {name!r}: expected "
        f"{root / (version or '<version>') / 'dataset_info.json'}, but {found}. Build it with "
        "`make dataset` (the synthetic capture, or DATA=<TotalCapture root>), or point "
        "--config.data.data_dir at the directory it was built into (data/tfds/<capture>).")


def dataset_split(name: str, split: str) -> tuple[str, str]:
    """(dataset, split) that a config's split name reads: ``split`` of ``name``, or, written
    ``<config>/<split>``, that split of another builder config of the same dataset and version.

    ``dataset_split("total_capture/pvh_cams1357", "pvh_cams2468/test")`` is
    ``("total_capture/pvh_cams2468", "test")``: a model trained on cameras 1, 3, 5, 7 tested on
    cameras 2, 4, 6, 8 (docs/protocol.md, "Camera subsets").
    """
    config, sep, plain = split.rpartition("/")
    if not sep:
        return name, split
    if not config or not plain or "/" in config:
        raise ValueError(f"split: expected <split> or <config>/<split>, got {split!r}")
    base, _, version = name.partition(":")
    family, slash, _ = base.rpartition("/")
    if not slash:
        raise ValueError(f"split {split!r} names a builder config, but the dataset {name!r} has "
                         "none (expected <dataset>/<config>)")
    return f"{family}/{config}" + (f":{version}" if version else ""), plain


def open_source(name: str, split: str, data_dir: str) -> Sequence[dict[str, Any]]:
    """The tfds random-access data source of ``name`` (e.g. ``total_capture/pvh``) for ``split``
    (or, for ``<config>/<split>``, of another config: :func:`dataset_split`).

    Raises FileNotFoundError naming the directory (see :func:`check_built`) when the dataset is
    not built there, instead of tfds's list of every dataset it knows.
    """
    name, split = dataset_split(name, split)
    check_built(name, data_dir)
    return tfds.data_source(name, split=split, data_dir=data_dir, download=False)


class SubsetSource:
    """A random-access view of ``source`` restricted to ``rows`` (in that order)."""

    def __init__(self, source: Sequence[Any], rows: np.ndarray):
        self.source = source
        self.rows = np.asarray(rows, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> Any:
        return self.source[int(self.rows[i])]


class CropViewSource:
    """The CPM's training records: one per view of each chosen example of a ``crops`` dataset
    (docs/conventions.md): record ``i`` is view ``i % C`` of example ``rows[i // C]``,
    ``{"crop": (S, S, 3) uint8, "uv": (J, 2) float32 crop pixels, "visible": (J,) float32}``,
    the ground truth's joints in that crop and whether each lies inside it."""

    def __init__(self, source: Sequence[Any], rows: np.ndarray, num_views: int):
        self.source = source
        self.rows = np.asarray(rows, np.int64)
        self.num_views = int(num_views)

    def __len__(self) -> int:
        return len(self.rows) * self.num_views

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        row, view = divmod(int(i), self.num_views)
        example = self.source[int(self.rows[row])]
        return {"crop": np.asarray(example["crops"][view], np.uint8),
                "uv": np.asarray(example["joints_2d_crop"][view], np.float32),
                "visible": np.asarray(example["joints_visible"][view], np.float32)}


CAMERA_KEYS = ("camera_intrinsics", "camera_dist", "camera_R", "camera_t")


class CropFrameSource:
    """Tri-CPM's evaluation records, one per chosen example of a ``crops`` dataset: its C views'
    ``crops (C, S, S, 3)`` uint8 and ``boxes (C, 3)`` (x0, y0, side: full-image pixels), the
    camera arrays (``CAMERA_KEYS``), the volume ``centre (3,)`` and ``targets (J, 3)``, the
    joints relative to it (metres)."""

    def __init__(self, source: Sequence[Any], rows: np.ndarray):
        self.source = source
        self.rows = np.asarray(rows, np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        example = self.source[int(self.rows[i])]
        centre = np.asarray(example["volume_centre"], np.float32)
        return {"crops": np.asarray(example["crops"], np.uint8),
                "boxes": np.asarray(example["crop_boxes"], np.float32),
                **{k: np.asarray(example[k], np.float32) for k in CAMERA_KEYS},
                "centre": centre,
                "targets": np.asarray(example["joints"], np.float32) - centre}


def matching_rows(index: FrameIndex, other: FrameIndex) -> np.ndarray:
    """``(N,)`` int64: for each row of ``index``, the row of ``other`` holding the same (subject,
    take, frame), or −1 where ``other`` has none (e.g. a crops dataset built with a coarser
    stride than the volumes)."""
    def keys(ix: FrameIndex) -> np.ndarray:
        return np.char.add(np.char.add(ix.subject.astype(str), "/"),
                           np.char.add(np.char.add(ix.sequence.astype(str), "#"),
                                       ix.frame.astype(str)))
    mine, theirs = keys(index), keys(other)
    order = np.argsort(theirs, kind="stable")
    at = np.searchsorted(theirs[order], mine)
    at = np.minimum(at, len(order) - 1)
    found = theirs[order][at] == mine
    return np.where(found, order[at], -1).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Per-frame records for grain (top-level classes: grain pickles them into worker processes).


class VolumeRecord(grain.transforms.Map):
    """Example → ``{"volume": (D,D,D) uint8, "targets": (J,3) f32 relative to the centre,
    "voxel_m": () f32, the voxel edge (volume_extent / D, metres), "floor_y_m": () f32, the
    floor's height relative to the centre (metres; the world's floor is y = 0)}``."""

    def map(self, example: dict[str, Any]) -> dict[str, np.ndarray]:
        centre = np.asarray(example["volume_centre"], np.float32)
        volume = np.asarray(example["volume"], np.uint8)
        return {
            "volume": volume,
            "targets": np.asarray(example["joints"], np.float32) - centre,
            "voxel_m": np.float32(example["volume_extent"]) / np.float32(volume.shape[0]),
            "floor_y_m": -centre[1],
        }


class FrameRecord(grain.transforms.Map):
    """Example → its index (subject, take, frame), ground truth, centre, and the IMU readings
    and action when it has them (everything but the volume)."""

    def map(self, example: dict[str, Any]) -> dict[str, np.ndarray]:
        check_example(example, with_volume=False)
        record = {
            "subject": np.int32(example["subject"]),
            "sequence": np.asarray(take_name(example)),
            "frame": np.int32(example["frame"]),
            "num_frames": np.int32(example["num_frames"]),
            "centre": np.asarray(example["volume_centre"], np.float32),
        }
        record["joints"] = np.asarray(example["joints"], np.float32)
        if has_imu(example):
            record |= {key: np.asarray(example[key], np.float32) for key in IMU_KEYS}
        if "action" in example:
            record["action"] = np.asarray(_as_str(example["action"]))
        return record


# Threads that read and transform records ahead of the consumer. Many threads contend for the GIL
# on few cores (grain's default of 16 reads slower than 2 on 2 cores); worker processes scale
# instead.
_READ = grain.ReadOptions(num_threads=2, prefetch_buffer_size=256)


def _iterate(ds: grain.MapDataset, worker_count: int) -> Iterator[Any]:
    ds = ds.to_iter_dataset(_READ)
    if worker_count > 0:
        ds = ds.mp_prefetch(grain.MultiprocessingOptions(num_workers=worker_count))
    return iter(ds)


def ordered_batches(
    source: Sequence[Any],
    operations: Sequence[grain.transforms.Map],
    *,
    batch_size: int,
    worker_count: int = 0,
) -> Iterator[dict[str, np.ndarray]]:
    """One ordered pass over ``source`` in batches (the last one may be short)."""
    ds = grain.MapDataset.source(source)
    for op in operations:
        ds = ds.map(op)
    return _iterate(ds.batch(batch_size, drop_remainder=False), worker_count)


def _check_rows(rows: tuple[int, int], batch_size: int) -> int:
    """The number of rows in ``rows`` = (start, stop), one of the equal blocks of a batch;
    ValueError otherwise."""
    start, stop = rows
    local = stop - start
    if not (0 <= start < stop <= batch_size) or batch_size % local or start % local:
        raise ValueError(f"rows: expected one of the equal blocks of a batch of {batch_size}, "
                         f"got {rows}")
    return local


def training_batches(
    source: Sequence[Any],
    operations: Sequence[grain.transforms.Map],
    *,
    batch_size: int,
    seed: int,
    start: int = 0,
    worker_count: int = 0,
    rows: tuple[int, int] | None = None,
) -> Iterator[dict[str, np.ndarray]]:
    """Endless shuffled full batches of ``source``, from batch number ``start`` on; of each
    batch only its rows ``rows`` = (start, stop) (default all: ``(0, batch_size)``).

    Epochs are reshuffled from ``seed`` (grain's per-epoch shuffle), and batch k is a pure
    function of (source, seed, k), so a run resumed at step k reads exactly the batches an
    uninterrupted one would: the data position needs no state of its own. With several JAX
    processes each reads only the rows of batch k that its devices hold (``rows``, from
    tcjax.training.distributed.local_rows): the global batch is the one-process batch, whatever the
    number of processes. (Grain's ShardByJaxProcess would give each process a shuffle of its own
    share of the records instead, so the global batch would change with the process count.)
    """
    if len(source) < batch_size:
        raise ValueError(
            f"source: needs at least batch_size={batch_size} records, got {len(source)}")
    rows = (0, batch_size) if rows is None else rows
    local = _check_rows(rows, batch_size)
    ds = grain.MapDataset.source(source).shuffle(seed=seed).repeat()
    for op in operations:
        ds = ds.map(op)
    # Lazy: blocks of `local` consecutive records; block q of every batch_size / local is this
    # process's part of a batch, and only its records are ever read.
    ds = ds.batch(local, drop_remainder=True)[rows[0] // local::batch_size // local]
    return _iterate(ds[start:], worker_count)


def batch_rows(num_records: int, batch_size: int, rows: tuple[int, int]) -> np.ndarray:
    """The record indices ``(K * (stop - start),)`` that rows ``rows`` = (start, stop) of each
    of the ``K = ceil(num_records / batch_size)`` batches of an ordered pass hold, the last
    batch padded by repeating the last record (so every batch has one shape)."""
    _check_rows(rows, batch_size)
    if num_records < 1:
        raise ValueError("source: no records to read")
    k = -(-num_records // batch_size)
    padded = np.minimum(np.arange(k * batch_size), num_records - 1).reshape(k, batch_size)
    return padded[:, rows[0]:rows[1]].reshape(-1)


# ---------------------------------------------------------------------------------------------
# The frame index and the per-frame cache.


@dataclasses.dataclass(frozen=True)
class FrameIndex:
    """Where each row of a split lives: ``subject (N,)``, ``sequence (N,)`` str, ``frame (N,)``."""

    subject: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray

    def __post_init__(self):
        n = len(self.subject)
        for name in ("sequence", "frame"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(
                    f"FrameIndex.{name}: expected shape ({n},), got {np.shape(getattr(self, name))}"
                )

    def __len__(self) -> int:
        return len(self.subject)


def holdout_mask(index: FrameIndex, num_frames: np.ndarray, fraction: float) -> np.ndarray:
    """Bool ``(N,)``: the last ``fraction`` of every sequence's frames, held out for validation.

    Holding out the *end* of each sequence (not random frames) keeps neighbouring, nearly equal
    frames on one side of the split; only the frames at the cut are close to training data.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"fraction: expected a value in [0, 1), got {fraction}")
    num_frames = np.asarray(num_frames)
    if num_frames.shape != index.frame.shape:
        raise ValueError(
            f"num_frames: expected shape {index.frame.shape}, got {num_frames.shape}"
        )
    return index.frame >= np.ceil((1.0 - fraction) * num_frames)


def window_rows(index: FrameIndex, look_back: int, segment: np.ndarray | None = None) -> np.ndarray:
    """Rows ``(N, look_back)`` of each frame's look-back window, oldest first, ending at itself.

    Windows stay inside one segment: the frames sharing subject, sequence and ``segment`` (e.g.
    the held-out flag), ordered by frame number. Near a segment's start the window repeats the
    segment's first frame. Frames missing from the split are skipped over, not invented.
    """
    if look_back < 1:
        raise ValueError(f"look_back: expected >= 1, got {look_back}")
    n = len(index)
    segment = np.zeros(n, np.int64) if segment is None else np.asarray(segment, np.int64)
    if segment.shape != (n,):
        raise ValueError(f"segment: expected shape ({n},), got {segment.shape}")
    _, sequence_id = np.unique(index.sequence, return_inverse=True)
    order = np.lexsort((index.frame, sequence_id, index.subject, segment))
    keys = np.stack([segment, index.subject, sequence_id], axis=1)[order]
    starts_segment = np.ones(n, bool)
    starts_segment[1:] = np.any(keys[1:] != keys[:-1], axis=1)
    # Position in sorted order of each segment's first frame, carried forward.
    first = np.maximum.accumulate(np.where(starts_segment, np.arange(n), 0))
    offsets = np.arange(-(look_back - 1), 1)
    positions = np.maximum(np.arange(n)[:, None] + offsets[None, :], first[:, None])
    rows = np.empty((n, look_back), np.int64)
    rows[order] = order[positions]
    return rows


class NpyArray:
    """One ``.npy`` file, memory-mapped on first use; pickles as its path (for grain workers)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._array: np.ndarray | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "_array": None}

    @property
    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = np.load(self.path, mmap_mode="r")
        return self._array

    def __getitem__(self, rows: Any) -> np.ndarray:
        return self.array[rows]

    def __len__(self) -> int:
        return len(self.array)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.array.shape


class FrameArrays:
    """A cache directory of per-frame arrays ``<name>.npy``, each with one row per frame."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)

    def has(self, name: str) -> bool:
        return (self.directory / f"{name}.npy").exists()

    def __getitem__(self, name: str) -> NpyArray:
        if not self.has(name):
            raise KeyError(f"{self.directory}: no cached array {name!r}")
        return NpyArray(self.directory / f"{name}.npy")

    def put(self, name: str, array: np.ndarray) -> None:
        files.write_npy(self.directory / f"{name}.npy", array)

    def index(self) -> FrameIndex:
        return FrameIndex(self["subject"][:], self["sequence"][:].astype(str), self["frame"][:])

    def __len__(self) -> int:
        return len(self["frame"])


def cache_frames(
    source: Sequence[dict[str, Any]],
    cache: FrameArrays,
    *,
    batch_size: int = 256,
    worker_count: int = 0,
) -> None:
    """Stores one pass of ``source``'s per-frame fields (``FrameRecord``: all but the volume) in
    ``cache``, one ``.npy`` per field.

    Skipped when the cache already holds them; the ``frame`` array is written last, so its
    presence marks a complete pass. A cache with another number of frames than ``source`` was
    made from other data: ValueError naming the directory. (Which dataset made a workdir's
    caches is checked by its fingerprint, tcjax.training.workdir.)
    """
    if cache.has("frame"):
        if len(cache) != len(source):
            raise ValueError(
                f"{cache.directory}: the cache holds {len(cache)} frames, the source has "
                f"{len(source)}: it was made from other data. Delete {cache.directory} to "
                "cache this source afresh.")
        return
    loader = ordered_batches(source, [FrameRecord()], batch_size=batch_size,
                             worker_count=worker_count)
    parts: dict[str, list[np.ndarray]] = {}
    for batch in loader:
        for name, value in batch.items():
            parts.setdefault(name, []).append(np.asarray(value))
    if not parts:
        raise ValueError("source: the split is empty")
    text = ("sequence", "action")
    for name in sorted(parts, key=lambda name: name == "frame"):
        array = np.concatenate(parts[name])
        cache.put(name, array.astype(str) if name in text else array)


class WindowSource:
    """Random access to look-back windows of per-frame estimates, relative to the frame's centre.

    Record ``i``: ``inputs (look_back, S, J, 3)`` float32, the window's estimates of the ``S``
    ``streams`` (world metres, one row per frame of ``frames``) expressed relative to the volume
    centre of its last frame ``windows[i, -1]``, so the window keeps its motion; and
    ``targets (J, 3)``, that frame's ground truth relative to the same centre.
    """

    def __init__(self, frames: FrameArrays, streams: Sequence[NpyArray], windows: np.ndarray):
        windows = np.asarray(windows, np.int64)
        if windows.ndim != 2:
            raise ValueError(f"windows: expected shape (N, look_back), got {windows.shape}")
        self.centre = frames["centre"]
        self.joints = frames["joints"]
        n = len(self.joints)
        for i, stream in enumerate(streams):
            if stream.shape != self.joints.shape:
                raise ValueError(f"streams[{i}]: expected shape {self.joints.shape} "
                                 f"(one row per frame), got {stream.shape}")
        if windows.size and (windows.min() < 0 or windows.max() >= n):
            raise ValueError(f"windows: rows must lie in [0, {n}), got [{windows.min()}, "
                             f"{windows.max()}]")
        self.streams = tuple(streams)
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        rows = self.windows[i]
        centre = np.asarray(self.centre[rows[-1]], np.float32)
        inputs = np.stack([np.asarray(s[rows]) for s in self.streams], axis=1)
        return {
            "inputs": (inputs - centre).astype(np.float32),
            "targets": (np.asarray(self.joints[rows[-1]]) - centre).astype(np.float32),
        }


# ---------------------------------------------------------------------------------------------
# Batches of one compiled shape.


def finite_rows(windows: np.ndarray, *arrays: NpyArray | np.ndarray) -> np.ndarray:
    """Indices of the windows ``(N, T)`` whose frames are finite in every per-frame array."""
    finite = np.ones(max(len(a) for a in arrays), bool)
    for array in arrays:
        values = np.asarray(array[:])
        finite &= np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    return np.flatnonzero(finite[windows].all(axis=1))
