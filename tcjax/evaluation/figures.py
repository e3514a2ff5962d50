"""The pictures of an evaluation: per-joint error bars, error over time, skeletons drawn on camera
frames, and a PVH volume's max-projections with the joints on it.

Each ``plot_*`` / ``draw_*`` function takes arrays and an output path, writes a PNG atomically
(``tcjax.util.files``) and returns the path; each ``*_figure`` function returns the figure a
``plot_*`` saves, with its axes, for a reader (or a test) to inspect. Figures use matplotlib's
object API with the Agg canvas (no pyplot, no ``matplotlib.use``: nothing global changes); frames
use OpenCV and are written pixel for pixel, so a joint lands exactly where
``tcjax.geometry.cameras.project`` puts it. Colours are fixed per stream (``STREAM_COLOURS``), so
one stream looks the same in every picture.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import jax
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tcjax.evaluation.tables import STREAM_NAMES, STREAMS, check_joints, check_predictions
from tcjax.geometry import metrics
from tcjax.geometry.cameras import Camera, num_cameras, project, scale_image
from tcjax.geometry.skeleton import TOTALCAPTURE_21, validate_parents
from tcjax.util import files

# matplotlib's tab10, one colour per stream (RGB hex); the mean-pose floor in tab10's grey, so
# it reads as a reference rather than one more method.
STREAM_COLOURS: Mapping[str, str] = {
    "pvh": "#1f77b4", "pvh_tsp": "#ff7f0e", "imu": "#2ca02c", "imu_tsp": "#d62728",
    "average": "#9467bd", "fused": "#8c564b", "mean_pose": "#7f7f7f", "tri_cpm": "#e377c2",
    "tri_cpm_tsp": "#bcbd22", "fused_tricpm": "#17becf",
}
assert set(STREAM_COLOURS) == set(STREAMS)

TRUTH_BGR = (0, 200, 0)
"""Colour of ground-truth skeletons drawn on frames (BGR, green)."""
ESTIMATE_BGR = (0, 0, 255)
"""Colour of estimated skeletons drawn on frames (BGR, red)."""
TRUTH_COLOUR = "#00c800"  # the same green for matplotlib
ESTIMATE_COLOUR = "#ff0000"


# --- figures -------------------------------------------------------------------------------------


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)  # attaches itself as fig.canvas
    return fig


def save_figure(fig: Figure, path: files.PathLike) -> Path:
    """Writes ``fig`` as a PNG at ``path`` atomically; returns the path."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return files.write_bytes(path, buf.getvalue())


def _legend_above(fig: Figure, ax: Axes, title: str, entries: int) -> None:
    # Above the axes, the legend never hides a bar or a line.
    fig.suptitle(title)
    ax.legend(
        ncols=entries, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False
    )


def _joint_names(names: Sequence[str] | None, num_joints: int) -> tuple[str, ...]:
    if names is None:
        if num_joints != TOTALCAPTURE_21.num_joints:
            raise ValueError(
                f"joint_names: required for {num_joints} joints (the default names are the "
                f"{TOTALCAPTURE_21.num_joints} TotalCapture joints)"
            )
        return TOTALCAPTURE_21.names
    if len(names) != num_joints:
        raise ValueError(f"joint_names: expected {num_joints} names, got {len(names)}")
    return tuple(names)


def per_joint_errors_figure(
    predictions: Mapping[str, np.ndarray],
    truth_TxJx3: np.ndarray,
    joint_names: Sequence[str] | None = None,
    title: str = "Per-joint error",
) -> tuple[Figure, Axes]:
    """The figure of ``plot_per_joint_errors`` and its axes: one bar container per stream (in
    ``STREAMS`` order, labelled with its display name), bar j over the x tick of joint j."""
    preds, truth = check_predictions(predictions, truth_TxJx3)
    names = _joint_names(joint_names, truth.shape[1])
    fig = _new_figure(max(6.0, 0.09 * len(names) * len(preds) + 2.0), 4.5)
    ax = fig.add_subplot()
    width = 0.8 / len(preds)
    x = np.arange(len(names))
    for i, (stream, pred) in enumerate(preds.items()):
        errors = metrics.per_joint_mpjpe(pred, truth, names)
        ax.bar(
            x + (i - (len(preds) - 1) / 2) * width,
            [errors[n] for n in names],
            width,
            label=STREAM_NAMES[stream],
            color=STREAM_COLOURS[stream],
        )
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_ylabel("MPJPE (mm)")
    ax.grid(axis="y", alpha=0.3)
    _legend_above(fig, ax, title, len(preds))
    return fig, ax


def plot_per_joint_errors(
    predictions: Mapping[str, np.ndarray],
    truth_TxJx3: np.ndarray,
    path: files.PathLike,
    joint_names: Sequence[str] | None = None,
    title: str = "Per-joint error",
) -> Path:
    """Grouped bars of each stream's per-joint MPJPE (mm) over all T frames; joint names on x.

    ``predictions``: ``{stream: (T, J, 3) metres}``; ``joint_names``: J names (default: the 21
    TotalCapture joints when J = 21).
    """
    fig, _ = per_joint_errors_figure(predictions, truth_TxJx3, joint_names, title)
    return save_figure(fig, path)


def error_over_time_figure(
    predictions: Mapping[str, np.ndarray],
    truth_TxJx3: np.ndarray,
    frames_T: np.ndarray | None = None,
    title: str = "Error over time",
) -> tuple[Figure, Axes]:
    """The figure of ``plot_error_over_time`` and its axes: one line per stream (in ``STREAMS``
    order, labelled with its display name), x the frame number, y the mean joint error in mm."""
    preds, truth = check_predictions(predictions, truth_TxJx3)
    num_frames = truth.shape[0]
    frames = np.arange(num_frames) if frames_T is None else np.asarray(frames_T)
    if frames.shape != (num_frames,):
        raise ValueError(f"frames_T: expected shape ({num_frames},), got {frames.shape}")
    order = np.argsort(frames, kind="stable")
    fig = _new_figure(8.0, 3.5)
    ax = fig.add_subplot()
    for stream, pred in preds.items():
        per_frame = metrics.joint_errors_mm(pred, truth).mean(axis=-1)
        ax.plot(
            frames[order],
            per_frame[order],
            label=STREAM_NAMES[stream],
            color=STREAM_COLOURS[stream],
            linewidth=1.2,
        )
    ax.set_xlabel("frame")
    ax.set_ylabel("mean joint error (mm)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    _legend_above(fig, ax, title, len(preds))
    return fig, ax


def plot_error_over_time(
    predictions: Mapping[str, np.ndarray],
    truth_TxJx3: np.ndarray,
    path: files.PathLike,
    frames_T: np.ndarray | None = None,
    title: str = "Error over time",
) -> Path:
    """One line per stream: mean joint error (mm) of each frame of ONE sequence against its frame.

    ``predictions``: ``{stream: (T, J, 3) metres}`` for the T frames of the sequence;
    ``frames_T``: their frame numbers (default ``0..T-1``); lines follow ascending frame number.
    Name the sequence in ``title`` (e.g. ``'S4 walking2'``).
    """
    fig, _ = error_over_time_figure(predictions, truth_TxJx3, frames_T, title)
    return save_figure(fig, path)


# --- skeletons on camera frames ------------------------------------------------------------------

_SUBPIXEL_BITS = 4  # cv2 drawing with fixed-point coordinates: joints placed to 1/16 pixel


def camera_at(cameras: Camera, c: int | np.ndarray) -> Camera:
    """Camera ``c`` of C stacked ``cameras``; for an integer array ``c``, those cameras stacked."""
    return jax.tree_util.tree_map(lambda leaf: leaf[c], cameras)


def draw_skeleton(
    image_HxWx3: np.ndarray,
    camera: Camera,
    joints_Jx3: np.ndarray,
    parents: Sequence[int],
    colour_bgr: tuple[int, int, int],
    thickness: int = 2,
) -> np.ndarray:
    """A copy of ``image_HxWx3`` (uint8 BGR, the camera's size) with the skeleton drawn on it.

    Joints (world metres) go through ``cameras.project``; a filled dot marks each joint and a line
    joins it to its parent. Joints behind the camera or not finite are left out, with their bones.
    """
    image = np.asarray(image_HxWx3)
    if image.dtype != np.uint8 or image.shape != (camera.height, camera.width, 3):
        raise ValueError(
            f"image_HxWx3: expected uint8 of shape ({camera.height}, {camera.width}, 3), "
            f"got {image.dtype} {image.shape}"
        )
    joints = check_joints(joints_Jx3, "joints_Jx3", (None, 3))
    parents = validate_parents(parents, joints.shape[0])
    uv, depth = (np.asarray(a, dtype=np.float64) for a in project(camera, joints))
    # Far outside the image a line's end is clipped by OpenCV anyway; the bound keeps the
    # fixed-point coordinates inside int32.
    limit = 4.0 * max(camera.width, camera.height)
    ok = (depth > 0) & np.all(np.isfinite(uv), axis=1) & np.all(np.abs(uv) < limit, axis=1)
    fixed = np.round(np.where(ok[:, None], uv, 0.0) * (1 << _SUBPIXEL_BITS))
    pts = fixed.astype(np.int64).tolist()  # OpenCV wants Python ints
    out = image.copy()
    for j, p in enumerate(parents):
        if p >= 0 and ok[j] and ok[p]:
            cv2.line(
                out,
                tuple(pts[p]),
                tuple(pts[j]),
                colour_bgr,
                thickness,
                cv2.LINE_AA,
                _SUBPIXEL_BITS,
            )
    radius = (thickness + 1) << _SUBPIXEL_BITS
    for j in np.flatnonzero(ok):
        cv2.circle(out, tuple(pts[j]), radius, colour_bgr, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
    return out


def _as_bgr_frames(images: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(images)
    if a.dtype != np.uint8 or a.ndim not in (4, 5) or (a.ndim == 5 and a.shape[-1] != 3):
        raise ValueError(
            f"{name}: expected uint8 (F, C, H, W, 3) BGR or (F, C, H, W) grey, "
            f"got {a.dtype} {a.shape}"
        )
    return a if a.ndim == 5 else np.repeat(a[..., None], 3, axis=-1)


def _check_frame_grid(
    images: np.ndarray, cameras: Camera, labels_F: Sequence[str] | None,
    camera_numbers: Sequence[int] | None,
) -> list[int]:
    """Checks that the ``(F, C, H, W, 3)`` ``images`` fit the C stacked ``cameras`` and that
    ``labels_F`` has F labels; returns the C camera numbers (default 1..C). ValueError else."""
    num_frames, num_cams = images.shape[:2]
    if num_cameras(cameras) != num_cams:
        raise ValueError(
            f"cameras: expected {num_cams} stacked cameras, got {num_cameras(cameras)}"
        )
    if images.shape[2:4] != (cameras.height, cameras.width):
        raise ValueError(
            f"images_FxCxHxWx3: expected frames of {cameras.height}x{cameras.width} "
            f"(the cameras'), "
            f"got {images.shape[2]}x{images.shape[3]}"
        )
    if labels_F is not None and len(labels_F) != num_frames:
        raise ValueError(f"labels_F: expected {num_frames} labels, got {len(labels_F)}")
    numbers = list(range(1, num_cams + 1)) if camera_numbers is None else list(camera_numbers)
    if len(numbers) != num_cams:
        raise ValueError(f"camera_numbers: expected {num_cams} numbers, got {len(numbers)}")
    return numbers


def _skeleton_tile(
    image_HxWx3: np.ndarray, camera: Camera, truth_Jx3: np.ndarray, estimate_Jx3: np.ndarray,
    parents: Sequence[int], text: str,
) -> np.ndarray:
    """One tile: the frame resized to ``camera``'s size, both skeletons and ``text`` on it."""
    tile = cv2.resize(image_HxWx3, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    # Truth a little thicker, so it still shows where the estimate lies on it.
    tile = draw_skeleton(tile, camera, truth_Jx3, parents, TRUTH_BGR, thickness=3)
    tile = draw_skeleton(tile, camera, estimate_Jx3, parents, ESTIMATE_BGR, thickness=2)
    cv2.putText(
        tile, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    return tile


def _draw_colour_key(grid: np.ndarray) -> None:
    """Writes "truth" and "estimate" in their colours at the top right of ``grid``, in place."""
    for i, (text, colour) in enumerate((("truth", TRUTH_BGR), ("estimate", ESTIMATE_BGR))):
        cv2.putText(
            grid,
            text,
            (grid.shape[1] - 80, 18 + 18 * i),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            colour,
            1,
            cv2.LINE_AA,
        )


def draw_skeletons_on_frames(
    images_FxCxHxWx3: np.ndarray,
    cameras: Camera,
    truth_FxJx3: np.ndarray,
    estimate_FxJx3: np.ndarray,
    path: files.PathLike,
    parents: Sequence[int] = TOTALCAPTURE_21.parents,
    labels_F: Sequence[str] | None = None,
    tile_width: int = 480,
    camera_numbers: Sequence[int] | None = None,
) -> Path:
    """A grid PNG, rows = F frames, columns = C cameras: ground truth (``TRUTH_BGR``) and the
    estimate (``ESTIMATE_BGR``, drawn on top) over each camera's frame; a colour key top right.

    ``images_FxCxHxWx3``: uint8 BGR frames (or ``(F, C, H, W)`` grey) of the size the stacked
    ``cameras`` (C of them) were calibrated for; joints in world metres. Each tile is resized to at
    most ``tile_width`` pixels wide BEFORE drawing (with ``cameras.scale_image``), so lines stay
    sharp; tile (f, c) then starts at pixel row ``f·h``, column ``c·w`` of the PNG. ``labels_F``
    (e.g. ``'S4 walking2 #120'``) are written in each row's first tile, and each tile is labelled
    with its camera's number from ``camera_numbers`` (C of them; default 1..C).
    """
    images = _as_bgr_frames(images_FxCxHxWx3, "images_FxCxHxWx3")
    num_frames, num_cams = images.shape[:2]
    numbers = _check_frame_grid(images, cameras, labels_F, camera_numbers)
    truth = check_joints(truth_FxJx3, "truth_FxJx3", (num_frames, None, 3))
    estimate = check_joints(estimate_FxJx3, "estimate_FxJx3", truth.shape)
    scaled = scale_image(cameras, min(1.0, tile_width / cameras.width))
    rows = []
    for f in range(num_frames):
        tiles = []
        for c in range(num_cams):
            text = f"cam {numbers[c]}"
            if labels_F is not None and c == 0:
                text = f"{labels_F[f]}  {text}"
            tiles.append(_skeleton_tile(images[f, c], camera_at(scaled, c), truth[f],
                                        estimate[f], parents, text))
        rows.append(np.concatenate(tiles, axis=1))
    grid = np.concatenate(rows, axis=0)
    _draw_colour_key(grid)
    ok, png = cv2.imencode(".png", grid)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode the frame grid for {path}")
    return files.write_bytes(path, png.tobytes())


# --- PVH volumes ---------------------------------------------------------------------------------


def world_to_voxel(
    points_Nx3: np.ndarray, centre_3: np.ndarray, extent: float, n: int
) -> np.ndarray:
    """Continuous voxel indices ``(N, 3)`` of world points (metres) in a cube of ``n³`` voxels of
    edge ``extent`` (metres) centred on ``centre_3``: the inverse of docs/conventions.md's
    ``world = centre + (idx − (n−1)/2) · extent / n``, so a voxel's centre maps to its index."""
    points = check_joints(points_Nx3, "points_Nx3", (None, 3))
    centre = check_joints(centre_3, "centre_3", (3,))
    if not (extent > 0 and n > 0):
        raise ValueError(f"extent, n: expected positive values, got {extent}, {n}")
    return (points - centre) / (extent / n) + (n - 1) / 2


# Panels of the max-projection figure: (title, projected-out axis, horizontal axis, vertical
# axis). World y is up, so it is vertical wherever it is shown; the top view looks down y.
_PANELS = (
    ("front: max over z", 2, 0, 1),
    ("side: max over x", 0, 2, 1),
    ("top: max over y", 1, 0, 2),
)
_AXIS_NAMES = "xyz"


def volume_projections_figure(
    volume_NxNxN: np.ndarray,
    centre_3: np.ndarray,
    extent: float,
    truth_Jx3: np.ndarray | None = None,
    estimate_Jx3: np.ndarray | None = None,
    parents: Sequence[int] = TOTALCAPTURE_21.parents,
    title: str = "PVH max-projections",
) -> tuple[Figure, tuple[Axes, Axes, Axes]]:
    """The figure of ``plot_volume_projections`` and its three axes (front, side, top).

    In every axes, data coordinates are voxel indices: the voxel (i, j, k) shows at the data point
    (horizontal index, vertical index) of the panel (front: (i, j), side: (k, j), top: (i, k)).
    """
    volume = np.asarray(volume_NxNxN)
    if volume.ndim != 3 or len(set(volume.shape)) != 1:
        raise ValueError(f"volume_NxNxN: expected a cube of shape (N, N, N), got {volume.shape}")
    n = volume.shape[0]
    skeletons = []
    for joints, name, colour in (
        (truth_Jx3, "truth_Jx3", TRUTH_COLOUR),
        (estimate_Jx3, "estimate_Jx3", ESTIMATE_COLOUR),
    ):
        if joints is not None:
            ijk = world_to_voxel(joints, centre_3, extent, n)
            skeletons.append((ijk, validate_parents(parents, len(ijk)), colour, name[:-4]))
    vmax = 255 if volume.dtype == np.uint8 else max(float(np.nanmax(volume)), 1e-12)
    fig = _new_figure(11.0, 4.0)
    axes = tuple(fig.subplots(1, 3))
    for ax, (panel, out_axis, h, v) in zip(axes, _PANELS, strict=True):
        image = volume.max(axis=out_axis)  # remaining axes keep their order, so (h, v) or (v, h)
        rows_are_v = [a for a in range(3) if a != out_axis].index(v) == 0
        image = image if rows_are_v else image.T
        ax.imshow(
            image,
            cmap="gray",
            vmin=0,
            vmax=vmax,
            origin="lower",
            interpolation="nearest",
            extent=(-0.5, n - 0.5, -0.5, n - 0.5),
        )
        for ijk, par, colour, label in skeletons:
            for j, p in enumerate(par):
                if p >= 0:
                    ax.plot(ijk[[p, j], h], ijk[[p, j], v], color=colour, linewidth=1.5)
            ax.plot(ijk[:, h], ijk[:, v], "o", color=colour, markersize=3.5, label=label)
        ax.set_xlim(-0.5, n - 0.5)
        ax.set_ylim(-0.5, n - 0.5)
        ax.set_title(panel, fontsize=10)
        ax.set_xlabel(f"{_AXIS_NAMES[h]} (voxel)")
        ax.set_ylabel(f"{_AXIS_NAMES[v]} (voxel)")
    if skeletons:
        axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{title} ({n}³ voxels of {1000 * extent / n:.0f} mm)")
    return fig, axes


def plot_volume_projections(
    volume_NxNxN: np.ndarray,
    centre_3: np.ndarray,
    extent: float,
    path: files.PathLike,
    truth_Jx3: np.ndarray | None = None,
    estimate_Jx3: np.ndarray | None = None,
    parents: Sequence[int] = TOTALCAPTURE_21.parents,
    title: str = "PVH max-projections",
) -> Path:
    """PNG of a PVH volume's max-projections along z, x and y (front, side, top) with skeletons.

    ``volume_NxNxN``: ``volume[i, j, k]`` over world x, y, z (docs/conventions.md), uint8 (0–255)
    or float; ``centre_3``, ``extent``: the grid's world centre and edge, metres; joints in world
    metres are mapped to voxel indices with ``world_to_voxel`` (truth green, estimate red).
    """
    fig, _ = volume_projections_figure(
        volume_NxNxN, centre_3, extent, truth_Jx3, estimate_Jx3, parents, title
    )
    return save_figure(fig, path)


# --- Tri-CPM: detections per view and the rejection ----------------------------------------------

INLIER_BGR = (0, 200, 0)
"""A detection the triangulation kept (BGR green)."""
REJECTED_BGR = (0, 0, 255)
"""A detection the sigmoid rejection dropped (BGR red)."""


def _detection_tile(image_HxWx3: np.ndarray, uv_Jx2: np.ndarray, conf_J: np.ndarray,
                    inlier_J: np.ndarray, scale: float, text: str) -> np.ndarray:
    """One view: the frame scaled by ``scale``, each detection a disc whose radius grows with
    its confidence, green when kept, a red cross when rejected; ``text`` and the kept count."""
    h, w = image_HxWx3.shape[:2]
    tile = cv2.resize(image_HxWx3, (round(w * scale), round(h * scale)),
                      interpolation=cv2.INTER_AREA)
    for uv, conf, kept in zip(uv_Jx2, conf_J, inlier_J, strict=True):
        if not (np.all(np.isfinite(uv)) and conf > 0):
            continue
        centre = tuple(int(v) for v in np.round(uv * scale * (1 << _SUBPIXEL_BITS)))
        radius = int((2 + 4 * float(np.clip(conf, 0, 1))) * (1 << _SUBPIXEL_BITS))
        if kept:
            cv2.circle(tile, centre, radius, INLIER_BGR, 2, cv2.LINE_AA, _SUBPIXEL_BITS)
        else:
            d = radius
            for sign in (1, -1):
                cv2.line(tile, (centre[0] - d, centre[1] - sign * d),
                         (centre[0] + d, centre[1] + sign * d), REJECTED_BGR, 2, cv2.LINE_AA,
                         _SUBPIXEL_BITS)
    label = f"{text}  kept {int(np.sum(inlier_J))}/{len(inlier_J)}"
    if not np.any(inlier_J):
        label += "  REJECTED"
    cv2.putText(tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                cv2.LINE_AA)
    return tile


def draw_detections_on_frames(
    images_CxHxWx3: np.ndarray,
    uv_CxJx2: np.ndarray,
    confidence_CxJ: np.ndarray,
    inliers_CxJ: np.ndarray,
    path: files.PathLike,
    labels_C: Sequence[str] | None = None,
    tile_width: int = 480,
) -> Path:
    """One frame's 2-D detections on each of its C views, in a row of tiles (a PNG).

    ``uv_CxJx2``: full-image pixels (u = column, v = row; pixel centres at integers, as
    ``tcjax.geometry.cameras.project``); ``confidence_CxJ`` in [0, 1] (the disc's size);
    ``inliers_CxJ``: the views the triangulation kept per joint (``Triangulation.inliers``):
    kept detections are green circles, rejected ones red crosses, and a view with none kept is
    labelled REJECTED. ``labels_C``: each tile's text (default ``cam 1``…). Each frame is
    scaled to ``tile_width`` pixels wide, up or down.
    """
    images = np.asarray(images_CxHxWx3)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"images_CxHxWx3: expected uint8 (C, H, W, 3) BGR, got {images.dtype} "
                         f"{images.shape}")
    C = images.shape[0]
    uv = np.asarray(uv_CxJx2, np.float64)
    conf, inliers = np.asarray(confidence_CxJ, np.float64), np.asarray(inliers_CxJ, bool)
    if uv.ndim != 3 or uv.shape[::2] != (C, 2) or conf.shape != uv.shape[:2] \
            or inliers.shape != uv.shape[:2]:
        raise ValueError(f"uv_CxJx2, confidence_CxJ, inliers_CxJ: expected shapes ({C}, J, 2), "
                         f"({C}, J), ({C}, J); got {uv.shape}, {conf.shape}, {inliers.shape}")
    labels = [f"cam {c + 1}" for c in range(C)] if labels_C is None else list(labels_C)
    if len(labels) != C:
        raise ValueError(f"labels_C: expected {C} labels, got {len(labels)}")
    # Small frames (the demo's 240 px) are enlarged too, so the detections stay legible.
    scale = tile_width / images.shape[2]
    grid = np.concatenate([_detection_tile(images[c], uv[c], conf[c], inliers[c], scale,
                                           labels[c]) for c in range(C)], axis=1)
    ok, png = cv2.imencode(".png", grid)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode the detections for {path}")
    return files.write_bytes(path, png.tobytes())


def rejection_figure(reprojection_px: np.ndarray, weights: np.ndarray, a: float, b: float,
                     title: str = "Re-projection error against the sigmoid weight"
                     ) -> tuple[Figure, Axes]:
    """The paper's error metric ``E = 1 / (1 + exp(a·x + b))`` as a curve over re-projection
    errors x (px), and the detections' (error, confidence · E) as points: where the curve
    crosses ½ (x = −b/a) a view stops counting as an inlier. Non-finite errors are left out."""
    err = np.asarray(reprojection_px, np.float64).reshape(-1)
    w = np.asarray(weights, np.float64).reshape(-1)
    if err.shape != w.shape:
        raise ValueError(f"weights: expected one per error ({err.shape}), got {w.shape}")
    ok = np.isfinite(err) & np.isfinite(w)
    half = -b / a
    x_max = max(4.0 * half, float(np.quantile(err[ok], 0.99)) if ok.any() else 0.0, 1.0)
    x = np.linspace(0.0, x_max, 200)
    fig = _new_figure(7.5, 4.0)
    ax = fig.add_subplot()
    ax.scatter(np.minimum(err[ok], x_max), w[ok], s=4, alpha=0.3, color="#1f77b4",
               label=f"detections ({int(ok.sum())}; confidence · E)")
    ax.plot(x, 1.0 / (1.0 + np.exp(a * x + b)), color="#d62728", label=f"E (a={a:g}, b={b:g})")
    ax.axvline(half, color="#7f7f7f", linestyle=":", label=f"E = ½ at {half:.1f} px")
    ax.set_xlabel("re-projection error (px)")
    ax.set_ylabel("weight")
    ax.set_ylim(-0.02, 1.02)
    _legend_above(fig, ax, title, 2)
    return fig, ax


def plot_rejection(reprojection_px: np.ndarray, weights: np.ndarray, a: float, b: float,
                   path: files.PathLike, title: str = "Re-projection error against the "
                   "sigmoid weight") -> Path:
    """``rejection_figure`` as a PNG at ``path``."""
    fig, _ = rejection_figure(reprojection_px, weights, a, b, title)
    return save_figure(fig, path)
