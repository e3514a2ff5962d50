"""Writing a whole synthetic capture in TotalCapture's layout, through tcjax.formats' writers.

``write_capture(out, config)`` draws the rig, the room, the subjects and every take's motion in
the calling process (cheap), sizes the renderer once for all of them (``render.plan_render``), then
writes each (subject, sequence) — ground truth, IMU files, IMU calibration, 8 videos — in a pool of
worker processes. Each take's content depends only on (seed, subject, sequence). Rendering the
videos dominates the time, and it and the disk grow linearly with the frames per take
(``DEFAULT_FRAMES``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import jax
import numpy as np
from tqdm import tqdm

from tcjax.formats import totalcapture as tc
from tcjax.geometry import rotations
from tcjax.geometry.cameras import Camera
from tcjax.synth import imu_sim, photometry, render, seeding
from tcjax.synth.imu_sim import ImuNoise
from tcjax.synth.motion import (
    SEQUENCES,
    Pose,
    capsule_endpoints,
    make_motion,
    pose_on_floor,
    smooth_signals,
)
from tcjax.synth.rig import make_rig
from tcjax.synth.subjects import Subject, make_subjects
from tcjax.util.progress import bar_options

DEFAULT_FRAMES = 1200
"""Frames per take of the generator's default capture (20 s at 60 Hz; real TotalCapture takes
are tens of seconds): long enough for a take to hold many distinct poses (counts per family in
docs/synthetic_imu.md). Time and disk grow linearly with frames: 5 subjects × 12 takes × 8
cameras × 1200 frames is 576,000 images at 480 × 270, about 40 MiB per take (``python -m
tcjax.synth`` prints how fast it wrote them). Shorter captures (the demo, the tests) pass
``frames`` themselves."""
_matrix_to_quat = jax.jit(rotations.matrix_to_quat_wxyz)
FLICKER_SIGMA = 0.03
"""Amplitude of the room's lighting flicker (relative gain), shared by all cameras."""


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """What to generate.

    Attributes:
      subjects: number of subjects, s1..sN.
      sequences: which takes, names from ``motion.SEQUENCES``.
      frames: frames per take (all streams: video, Vicon, IMU have this length and start together).
      width, height: image size, pixels.
      fps: frame rate of every stream.
      seed: the one seed everything derives from.
      num_cameras: cameras on the ring.
      noise: IMU imperfections.
      batch: frames rendered per jit call.
    """

    subjects: int = 5
    sequences: tuple[str, ...] = SEQUENCES
    frames: int = DEFAULT_FRAMES
    width: int = 480
    height: int = 270
    fps: float = 60.0
    seed: int = 0
    num_cameras: int = 8
    noise: ImuNoise = ImuNoise()
    batch: int = 32

    def __post_init__(self) -> None:
        unknown = [s for s in self.sequences if s.lower() not in SEQUENCES]
        if unknown or not self.sequences:
            raise ValueError(f"sequences: expected names from {SEQUENCES}, got {self.sequences}")
        if self.subjects < 1 or self.frames < 3 or self.fps <= 0 or self.num_cameras < 1:
            raise ValueError(
                "subjects, frames, fps, num_cameras: expected >= 1, >= 3, > 0, >= 1; got "
                f"{self.subjects}, {self.frames}, {self.fps}, {self.num_cameras}"
            )
        if self.width < 2 or self.height < 2 or self.width % 2 or self.height % 2:
            # The videos are yuv420 mp4s, which hold even sizes only (see formats.write_video).
            raise ValueError(
                f"width, height: expected even sizes >= 2, got {self.width}x{self.height}"
            )


@dataclasses.dataclass(frozen=True, eq=False)
class SequenceTask:
    """Everything one worker needs to write one (subject, sequence); plain picklable values."""

    out: Path
    config: SynthConfig
    subject: Subject
    sequence: str
    pose: Pose
    rig: tuple[Camera, ...]
    plates: tuple[np.ndarray, ...]
    plan: render.RenderPlan


@dataclasses.dataclass(frozen=True)
class SequenceReport:
    subject: int
    sequence: str
    frames: int
    bytes_written: int
    seconds: float


def _numpy_camera(cam: Camera) -> Camera:
    """The camera with NumPy leaves (picklable across processes without a JAX device)."""
    return jax.tree.map(np.asarray, cam)


def sequence_index(sequence: str) -> int:
    """Stable id of a sequence for seeding: its position in ``SEQUENCES``."""
    return SEQUENCES.index(sequence.lower())


def take_pose(subject: Subject, sequence: str, config: SynthConfig) -> Pose:
    """The motion of ``subject`` in ``sequence`` (deterministic in the seed), on the floor."""
    rng = seeding.stream(config.seed, seeding.MOTION, subject.number, sequence_index(sequence))
    motion = make_motion(sequence, config.frames, config.fps, rng)
    return pose_on_floor(motion, subject.skeleton, subject.body)


def _appearance(subject: Subject) -> render.BodyAppearance:
    return render.BodyAppearance(
        subject.body.radius_K, subject.albedo_Mx3_bgr[subject.body.material_K]
    )


def _write_imus(task: SequenceTask, paths: tc.SequencePaths) -> None:
    cfg, subject = task.config, task.subject
    ids = (subject.number, sequence_index(task.sequence))
    rig = imu_sim.make_imu_rig(subject, seeding.stream(cfg.seed, seeding.IMU_RIG, subject.number))
    readings = imu_sim.simulate_imus(
        task.pose, rig, cfg.fps, cfg.noise, seeding.stream(cfg.seed, seeding.IMU_READINGS, *ids)
    )
    tc.write_xsens(paths.imu, readings.q_imu_TxSx4, readings.acc_TxSx3)
    tc.write_xsens_aux(
        paths.imu_aux,
        readings.q_imu_TxSx4,
        readings.acc_TxSx3,
        readings.gyro_TxSx3,
        readings.mag_TxSx3,
    )
    q_bone, q_ref = imu_sim.calibration_with_error(
        rig, cfg.noise, seeding.stream(cfg.seed, seeding.IMU_CALIBRATION_ERROR, *ids)
    )
    tc.write_imu_calibration(paths.calib_imu_bone, q_bone)
    tc.write_imu_calibration(paths.calib_imu_ref, q_ref)


def _write_videos(task: SequenceTask, paths: tc.SequencePaths) -> None:
    cfg, subject = task.config, task.subject
    ids = (subject.number, sequence_index(task.sequence))
    a, b = capsule_endpoints(task.pose.R_global_TxJx3x3, task.pose.positions_TxJx3, subject.body)
    room_rng = seeding.stream(cfg.seed, seeding.LIGHTING, *ids)
    # The room's light: a slow wander plus a little frame-to-frame flicker, seen by every camera.
    wander = smooth_signals(room_rng, cfg.frames, cfg.fps, (0.1, 2.0), 1)[:, 0]
    jitter = np.clip(room_rng.normal(size=cfg.frames), -3, 3) / 3
    flicker = 1 + FLICKER_SIGMA * (0.8 * wander + 0.2 * jitter)
    appearance = _appearance(subject)
    for c, (cam, plate) in enumerate(zip(task.rig, task.plates, strict=True)):
        lighting = photometry.make_lighting(
            seeding.stream(cfg.seed, seeding.LIGHTING, *ids, c + 1),
            flicker,
            cfg.fps,
            cfg.width,
            cfg.height,
        )
        frames = render.render_camera(
            cam, task.plan, plate, lighting, appearance, a, b, batch=cfg.batch
        )
        tc.write_video(paths.videos[c], frames, cfg.fps)


def write_sequence(task: SequenceTask) -> SequenceReport:
    """Writes one (subject, sequence) directory; returns what it wrote."""
    start = time.perf_counter()
    cfg, subject = task.config, task.subject
    paths = tc.sequence_paths(task.out, subject.number, task.sequence, cfg.num_cameras)
    paths.directory.mkdir(parents=True, exist_ok=True)
    tc.write_vicon_positions(paths.gt_pos, task.pose.positions_TxJx3)
    quat = np.asarray(_matrix_to_quat(task.pose.R_global_TxJx3x3))
    tc.write_vicon_orientations(paths.gt_ori, quat)
    _write_imus(task, paths)
    _write_videos(task, paths)
    written = sum(f.stat().st_size for f in paths.directory.rglob("*") if f.is_file())
    return SequenceReport(
        subject.number, task.sequence, cfg.frames, written, time.perf_counter() - start
    )


def _init_worker() -> None:
    """Worker processes share the machine's cores among themselves: one thread each."""
    cv2.setNumThreads(1)


def _run(tasks: Sequence[SequenceTask], workers: int, progress: bool) -> list[SequenceReport]:
    bar = tqdm(total=len(tasks), unit="seq", desc="synth", disable=not progress,
               **bar_options())
    reports = []
    try:
        if workers <= 1:
            for task in tasks:
                reports.append(write_sequence(task))
                bar.update()
            return reports
        # spawn, not fork: JAX's runtime threads do not survive a fork.
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=context, initializer=_init_worker
        ) as pool:
            futures = [pool.submit(write_sequence, t) for t in tasks]
            for future in concurrent.futures.as_completed(futures):
                reports.append(future.result())
                bar.update()
        return sorted(reports, key=lambda r: (r.subject, sequence_index(r.sequence)))
    finally:
        bar.close()


def write_capture(
    out: str | os.PathLike, config: SynthConfig, workers: int = 1, progress: bool = False
) -> list[SequenceReport]:
    """Writes a synthetic capture under ``out``: calibration.cal, clean_plates/camK.png and
    sN/<seq>/... for every subject and sequence of ``config`` (see tcjax.formats.totalcapture for
    the layout). ``workers`` > 1 writes sequences in parallel processes. Returns one report per
    sequence, in subject and sequence order."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config
    rig = [
        _numpy_camera(c)
        for c in make_rig(
            cfg.width,
            cfg.height,
            rng=seeding.stream(cfg.seed, seeding.RIG),
            num_cameras=cfg.num_cameras,
        )
    ]
    tc.write_calibration(tc.calibration_path(out), rig)
    room = render.make_room(seeding.stream(cfg.seed, seeding.SCENE))
    plates = tuple(render.render_background(cam, room) for cam in rig)
    for k, plate in enumerate(plates, start=1):
        path = tc.clean_plate_path(out, k)
        path.parent.mkdir(parents=True, exist_ok=True)
        tc.write_clean_plate(path, plate)
    subjects = make_subjects(cfg.subjects, cfg.seed)
    sequences = sorted({s.lower() for s in cfg.sequences}, key=sequence_index)
    poses = {(s.number, q): take_pose(s, q, cfg) for s in subjects for q in sequences}
    endpoints = [
        (
            *capsule_endpoints(pose.R_global_TxJx3x3, pose.positions_TxJx3, subjects[n - 1].body),
            subjects[n - 1].body.radius_K,
        )
        for (n, _), pose in poses.items()
    ]
    plan = render.plan_render(rig, endpoints)
    tasks = [
        SequenceTask(out, cfg, s, q, poses[(s.number, q)], tuple(rig), plates, plan)
        for s in subjects
        for q in sequences
    ]
    return _run(tasks, workers, progress)
