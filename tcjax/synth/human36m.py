"""A synthetic Human3.6M release in the real layout, written through tcjax.formats.human36m.

    python -m tcjax.synth.human36m --out data/synth_h36m [--frames 50] [--width 200] ...

Writes, for subjects S1, S5, S6, S7, S8, S9, S11 and all 15 actions × 2 sub-actions (the stems
each subject has in the release, ``RELEASE_STEMS``, with S1's ``TakingPhoto`` / ``WalkingDog``
spelling), per sequence: ``MyPoseFeatures/D3_Positions/<stem>.cdf`` (32 joints, mm, +z up),
``Videos/<stem>.<camera>.mp4`` and ``MySegmentsMat/ground_truth_bs/<stem>.<camera>.mat`` (the
renderer's silhouettes, MATLAB v7.3) for the four cameras, and ``camera-parameters.json`` (the
community format). Like the release: cameras 54138969 and 60457274 are 2 rows taller than the
others (the release's 1000×1002 against 1000×1000, here ``width × height+2``); the videos and
masks of some sequences are a few frames shorter than their poses (``frame_shortfall``); and
``S11/Videos/Directions.54138969.mp4`` is corrupt (unreadable bytes).

Bodies and motions are tcjax.synth's (TotalCapture's 21-joint skeleton, mapped onto the 32
joints by ``JOINT_SOURCES``): each subject has its own body, each action its own motion family
and seed; no motion sits down (``Sitting``, ``SittingDown`` stand and gesture). The capture
area is shrunk to H36M's (``AREA_SCALE``). The real videos are 1000 pixels wide; the defaults
here (``DEFAULT_*``) keep writing plus building the ``pvh`` dataset to a few minutes on 2 cores.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import jax
import numpy as np

from tcjax.formats import human36m as h36m
from tcjax.formats import totalcapture as tc
from tcjax.formats.human36m.layout import ACTIONS, CAMERA_IDS, FPS, SUBJECTS
from tcjax.geometry import cameras as cameras_lib
from tcjax.geometry.cameras import Camera
from tcjax.geometry.skeleton import TOTALCAPTURE_21
from tcjax.synth import photometry, render, seeding
from tcjax.synth.motion import Pose, capsule_endpoints, make_motion, pose_on_floor
from tcjax.synth.subjects import Subject, make_subjects

DEFAULT_FRAMES = 50
"""Pose frames per sequence (1 s at 50 Hz; the release's are 1–5 thousand)."""
DEFAULT_WIDTH, DEFAULT_HEIGHT = 200, 200
"""Image size of cameras 55011271 and 58860488; the other two are 2 rows taller."""
TALL_CAMERAS = ("54138969", "60457274")
AREA_SCALE = 0.5
"""tcjax.synth's walks span ±2 m; H36M's capture area is about half of that across."""

# Each subject's two stems per action, where they differ from (Action, Action 1): the release's
# names as karfly/learnable-triangulation-pytorch human36m_preprocessing/action_to_una_dinosauria.py
# lists them, with S1's TakingPhoto / WalkingDog spelling (VideoPose3D renames them).
_STEM_OVERRIDES: dict[int, dict[str, tuple[str, str]]] = {
    1: {"Eating": ("Eating", "Eating 2"), "Sitting": ("Sitting 1", "Sitting 2"),
        "SittingDown": ("SittingDown", "SittingDown 2"),
        "Photo": ("TakingPhoto", "TakingPhoto 1"), "WalkDog": ("WalkingDog", "WalkingDog 1")},
    5: {"Directions": ("Directions 1", "Directions 2"),
        "Discussion": ("Discussion 2", "Discussion 3"), "Greeting": ("Greeting 1", "Greeting 2"),
        "Photo": ("Photo", "Photo 2"), "Waiting": ("Waiting 1", "Waiting 2")},
    6: {"Eating": ("Eating 1", "Eating 2"), "Posing": ("Posing", "Posing 2"),
        "Sitting": ("Sitting 1", "Sitting 2"), "Waiting": ("Waiting", "Waiting 3")},
    7: {"Phoning": ("Phoning", "Phoning 2"), "Waiting": ("Waiting 1", "Waiting 2"),
        "Walking": ("Walking 1", "Walking 2")},
    8: {"WalkTogether": ("WalkTogether 1", "WalkTogether 2")},
    9: {"Discussion": ("Discussion 1", "Discussion 2")},
    11: {"Discussion": ("Discussion 1", "Discussion 2"), "Greeting": ("Greeting", "Greeting 2"),
         "Phoning": ("Phoning 2", "Phoning 3"), "Smoking": ("Smoking", "Smoking 2")},
}  # fmt: skip


def release_stems(subject: int) -> dict[str, tuple[str, str]]:
    """action → the subject's two stems (``_STEM_OVERRIDES``, else ``(A, 'A 1')``)."""
    overrides = _STEM_OVERRIDES.get(subject, {})
    return {a: overrides.get(a, (a, f"{a} 1")) for a in ACTIONS}


RELEASE_STEMS = {s: release_stems(s) for s in SUBJECTS}

_FAMILY = {"Directions": "acting", "Discussion": "acting", "Eating": "freestyle",
           "Greeting": "acting", "Phoning": "acting", "Photo": "acting", "Posing": "rom",
           "Purchases": "walking", "Sitting": "rom", "SittingDown": "freestyle",
           "Smoking": "acting", "Waiting": "freestyle", "WalkDog": "walking",
           "Walking": "walking", "WalkTogether": "walking"}  # fmt: skip
"""Motion family (tcjax.synth.motion) of each action; seeds differ per action and sub-action."""

# For each of the release's 32 joints, the TotalCapture joint that stands for it (sites and toes
# take their joint's position).
_TC = {n: i for i, n in enumerate(TOTALCAPTURE_21.names)}
JOINT_SOURCES: tuple[int, ...] = tuple(_TC[n] for n in (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "RightFoot", "RightFoot",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftFoot", "LeftFoot",
    "Spine", "Spine2", "Spine3", "Neck", "Head",
    "Spine3", "LeftArm", "LeftForeArm", "LeftHand", "LeftHand", "LeftHand", "LeftHand",
    "LeftHand", "Spine3", "RightArm", "RightForeArm", "RightHand", "RightHand", "RightHand",
    "RightHand", "RightHand",
))  # fmt: skip
_look_at = jax.jit(cameras_lib.look_at)


@dataclasses.dataclass(frozen=True)
class H36MSynthConfig:
    """What to write: ``subjects`` and ``actions`` (names of ``ACTIONS``), ``frames`` pose
    frames per sequence, ``width`` × ``height`` pixels (even; the tall cameras get +2 rows),
    ``seed``, and ``batch`` frames rendered per jit call."""

    subjects: tuple[int, ...] = SUBJECTS
    actions: tuple[str, ...] = ACTIONS
    frames: int = DEFAULT_FRAMES
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    seed: int = 0
    batch: int = 32

    def __post_init__(self) -> None:
        if not set(self.subjects) <= set(SUBJECTS) or not self.subjects:
            raise ValueError(f"subjects: expected some of {SUBJECTS}, got {self.subjects}")
        if not set(self.actions) <= set(ACTIONS) or not self.actions:
            raise ValueError(f"actions: expected some of {ACTIONS}, got {self.actions}")
        if self.frames < 8 or self.width < 32 or self.height < 32 or self.width % 2 or \
                self.height % 2:
            raise ValueError("frames >= 8 and even width, height >= 32 expected, got "
                             f"{self.frames}, {self.width}x{self.height}")


def image_hw(config: H36MSynthConfig, camera: str) -> tuple[int, int]:
    """(height, width) of ``camera``'s videos and masks."""
    return config.height + (2 if camera in TALL_CAMERAS else 0), config.width


def frame_shortfall(subject: int, subaction: int, camera: str) -> int:
    """How many frames the videos and masks of a sequence lack against its poses: 0 for most,
    1–3 for some (the release's counts differ by a few frames), the same rule for every seed."""
    k = (subject * 7 + subaction * 3 + CAMERA_IDS.index(camera)) % 5
    return (0, 0, 1, 0, 3)[k]


def make_rig(config: H36MSynthConfig, subject: int) -> list[Camera]:
    """The four cameras for ``subject``: placed as the release's (about 5.3 m from the middle,
    1.5 m up, in the corners of a 3.6 × 10 m room, looking at the middle), intrinsics as the
    release's (f ≈ 1.15 × width, k1 ≈ −0.2, k2 ≈ 0.24, small tangential terms) shared by every
    subject; the placement moves a few centimetres between subjects, as the release's does."""
    shared = seeding.stream(config.seed, seeding.RIG, 0)
    per_subject = seeding.stream(config.seed, seeding.RIG, subject)
    corners = ((1.8, -5.0), (1.8, 5.0), (-1.8, -5.2), (-1.8, 3.8))
    rig = []
    for cam_id, (x, z) in zip(CAMERA_IDS, corners, strict=True):
        h, w = image_hw(config, cam_id)
        f = 1.147 * w * shared.uniform(0.995, 1.005)
        position = np.array([x, 1.55, z]) + per_subject.normal(0, 0.03, 3)
        target = np.array([0.0, 1.0, 0.0]) + per_subject.normal(0, 0.05, 3)
        R, t = (np.asarray(v, np.float64) for v in _look_at(position, target))
        dist = np.array([-0.2, 0.245, -0.001, -0.001, 0.0]) + shared.normal(0, 0.003, 5) * [
            1, 1, 0.3, 0.3, 0.3]  # fmt: skip
        rig.append(Camera(fx=np.float64(f), fy=np.float64(f * shared.uniform(0.998, 1.002)),
                          cx=np.float64((w - 1) / 2 + shared.uniform(-3, 3) * w / 1000),
                          cy=np.float64((h - 1) / 2 + shared.uniform(-5, 5) * w / 1000),
                          dist=dist, R=R, t=t, width=w, height=h))
    return rig


@dataclasses.dataclass(frozen=True, eq=False)
class SequenceTask:
    """One (subject, stem) to write; plain picklable values."""

    out: Path
    config: H36MSynthConfig
    subject: Subject
    number: int  # the release's subject number
    action: str
    subaction: int
    stem: str
    rig: tuple[Camera, ...]
    plates: tuple[np.ndarray, ...]
    pose: Pose | None = None
    plans: tuple[render.RenderPlan, ...] = ()


def _joints_32(positions_TxJx3: np.ndarray) -> np.ndarray:
    return np.asarray(positions_TxJx3)[:, list(JOINT_SOURCES)]


def take_pose(config: H36MSynthConfig, subject: Subject, number: int, action: str,
              subaction: int) -> Pose:
    """The motion of one sequence on its subject, feet on the floor (deterministic in the seed)."""
    rng = seeding.stream(config.seed, seeding.MOTION, number, ACTIONS.index(action), subaction)
    motion = make_motion(f"{_FAMILY[action]}{subaction}", config.frames, FPS, rng)
    motion = dataclasses.replace(motion, root_xz_Tx2=motion.root_xz_Tx2 * AREA_SCALE)
    return pose_on_floor(motion, subject.skeleton, subject.body)


def render_views(
    cam: Camera, plate: np.ndarray, lighting: photometry.Lighting, task: SequenceTask,
    a_TxKx3: np.ndarray, b_TxKx3: np.ndarray, plan: render.RenderPlan,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(frame HxWx3 uint8 BGR, silhouette HxW bool) per frame of one camera: the renderer's
    ``render_camera``, keeping the mask it draws the body with."""
    appearance = task.subject
    radius = np.asarray(appearance.body.radius_K, np.float32)
    K = len(radius)
    albedo = np.zeros((render.MAX_CAPSULES + 1, 3), np.float32)
    albedo[:K] = appearance.albedo_Mx3_bgr[appearance.body.material_K]
    lo, _, visible = render.capsule_boxes(cam, a_TxKx3, b_TxKx3, radius)
    crop, patch = render.place_patches(plan, lo, visible)
    consts = (jax.numpy.asarray(render.camera_rays(cam)), jax.numpy.asarray(cam.R, np.float32),
              jax.numpy.asarray(cam.t, np.float32),
              jax.numpy.asarray(render.LIGHT_DIRECTION, np.float32),
              jax.numpy.asarray(albedo), jax.numpy.asarray(radius))
    gain = np.asarray(lighting.gain_T, np.float32)
    lit = photometry.LitPlates(plate)
    T, batch = len(a_TxKx3), task.config.batch
    Hc, Wc = plan.crop
    for start in range(0, T, batch):
        sel = np.minimum(np.arange(start, start + batch), T - 1)
        colour, mask = render.render_body_crops(*consts, a_TxKx3[sel], b_TxKx3[sel], crop[sel],
                                                patch[sel], visible[sel], gain[sel], plan=plan)
        colour, mask = np.asarray(colour), np.asarray(mask)
        for i in range(min(batch, T - start)):
            f = start + i
            frame = photometry.finish_frame(lit(gain[f]), colour[i], mask[i], crop[f], lighting,
                                            lighting.noise_offset_Tx2[f])
            full = np.zeros((cam.height, cam.width), bool)
            r, c = crop[f]
            full[r:r + Hc, c:c + Wc] = mask[i] > 0
            yield frame, full


def write_sequence(task: SequenceTask) -> float:
    """Writes one sequence's pose file, 4 videos and 4 mask files; returns the seconds taken."""
    start = time.perf_counter()
    cfg, root, n = task.config, task.out, task.number
    pose = task.pose
    h36m.write_d3_positions(h36m.pose_path(root, n, task.stem), _joints_32(pose.positions_TxJx3))
    a, b = capsule_endpoints(pose.R_global_TxJx3x3, pose.positions_TxJx3, task.subject.body)
    for c, (cam_id, cam, plate) in enumerate(zip(CAMERA_IDS, task.rig, task.plates,
                                                 strict=True)):
        keep = cfg.frames - frame_shortfall(n, task.subaction, cam_id)
        plan = task.plans[c]
        lighting = photometry.make_lighting(
            seeding.stream(cfg.seed, seeding.LIGHTING, n, ACTIONS.index(task.action),
                           task.subaction, c), np.ones(cfg.frames), FPS, cam.width, cam.height)
        frames, masks = [], []
        for frame, mask in render_views(cam, plate, lighting, task, a, b, plan):
            frames.append(frame)
            masks.append(mask)
        video = h36m.video_path(root, n, task.stem, cam_id)
        if (n, task.stem, cam_id) in h36m.KNOWN_CORRUPT:
            video.parent.mkdir(parents=True, exist_ok=True)
            video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 4)
        else:
            tc.write_video(video, frames[:keep], FPS)
        h36m.write_masks(h36m.mask_path(root, n, task.stem, cam_id), masks[:keep])
    return time.perf_counter() - start


def _init_worker() -> None:
    cv2.setNumThreads(1)


def write_release(out: str | Path, config: H36MSynthConfig = H36MSynthConfig(),
                  workers: int = 1) -> int:
    """Writes the synthetic release under ``out``; returns the number of sequences written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    subjects = make_subjects(len(SUBJECTS), config.seed)  # one body per release subject
    by_number = dict(zip(SUBJECTS, subjects, strict=True))
    rigs = {n: make_rig(config, n) for n in config.subjects}
    h36m.write_cameras(h36m.camera_file_path(out), rigs)
    room = render.make_room(seeding.stream(config.seed, seeding.SCENE))
    tasks = []
    for n in config.subjects:
        plates = tuple(render.render_background(cam, room) for cam in rigs[n])
        for action in config.actions:
            for subaction, stem in enumerate(RELEASE_STEMS[n][action], start=1):
                pose = take_pose(config, by_number[n], n, action, subaction)
                tasks.append(SequenceTask(out, config, by_number[n], n, action, subaction, stem,
                                          tuple(rigs[n]), plates, pose))
    # One render plan per image size for the whole release, so each compiles once.
    sizes = {(c.height, c.width) for cams in rigs.values() for c in cams}
    plans = {}
    for hw in sorted(sizes):
        cams = [c for cams in rigs.values() for c in cams if (c.height, c.width) == hw]
        ends = [(*capsule_endpoints(t.pose.R_global_TxJx3x3, t.pose.positions_TxJx3,
                                    t.subject.body), t.subject.body.radius_K) for t in tasks]
        plans[hw] = render.plan_render(cams, ends)
    tasks = [dataclasses.replace(t, plans=tuple(plans[(c.height, c.width)] for c in t.rig))
             for t in tasks]
    if workers <= 1:
        for task in tasks:
            write_sequence(task)
    else:
        context = multiprocessing.get_context("spawn")  # JAX's threads do not survive a fork
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context,
                                                    initializer=_init_worker) as pool:
            for future in concurrent.futures.as_completed(
                    [pool.submit(write_sequence, t) for t in tasks]):
                future.result()
    return len(tasks)


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m tcjax.synth.human36m", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="release root to write")
    p.add_argument("--subjects", default=",".join(map(str, SUBJECTS)))
    p.add_argument("--actions", default=",".join(ACTIONS))
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES)
    p.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    p.add_argument("--height", type=int, default=DEFAULT_HEIGHT)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args(argv)
    config = H36MSynthConfig(
        subjects=tuple(int(s) for s in args.subjects.split(",")),
        actions=tuple(args.actions.split(",")), frames=args.frames, width=args.width,
        height=args.height, seed=args.seed)
    start = time.perf_counter()
    n = write_release(args.out, config, args.workers)
    print(f"{n} sequences in {args.out} ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
