"""A small in-memory stand-in for the tfds data source: random but self-consistent examples.

Every example has exactly the keys, shapes and dtypes of docs/conventions.md ("The dataset
example", ``tcjax.data.protocol.example_spec``); the cameras are placeholders nothing here reads.
The performer walks a straight line while turning; the skeleton holds its rest pose (all local
rotations identity) under the turning root, so ground-truth positions, joint orientations and IMU
readings (identity calibration: each IMU reads its bone's global orientation) agree, and the
volume lights the voxels at the joints. Rows are shuffled, as tfds shuffles, so readers cannot
rely on order.
"""

from __future__ import annotations

import cv2
import numpy as np

from tcjax.data import protocol
from tcjax.geometry import rotations
from tcjax.geometry.cameras import look_at, make_camera, project
from tcjax.geometry.skeleton import (
    IMU_SITES,
    REST_ROOT_ROTATION,
    TOTALCAPTURE_21,
    imu_joint_indices,
)
from tests.oracles.kinematics_numpy import rest_positions

VOLUME_SIZE = 30
EXTENT = 2.4  # metres, the cube's edge


def splat(points_Jx3: np.ndarray, centre: np.ndarray, size: int = VOLUME_SIZE,
          extent: float = EXTENT) -> np.ndarray:
    """A (size,)*3 uint8 volume lighting the voxel nearest each point (world metres)."""
    voxel = extent / size
    idx = np.rint((points_Jx3 - centre) / voxel + (size - 1) / 2).astype(int)
    idx = idx[np.all((idx >= 0) & (idx < size), axis=1)]
    volume = np.zeros((size, size, size), np.uint8)
    volume[idx[:, 0], idx[:, 1], idx[:, 2]] = 255
    return volume


class FakeCapture:
    """Random-access source: ``len()`` and ``[i]`` → one example dict, like tfds.data_source."""

    def __init__(self, subjects=(1, 2), sequences=("walking1", "acting1"), num_frames=12,
                 seed=0):
        rng = np.random.default_rng(seed)
        keys = [(s, q, f) for s in subjects for q in sequences for f in range(num_frames)]
        self.keys = [keys[i] for i in rng.permutation(len(keys))]
        self.num_frames = num_frames
        self.start = {(s, q): rng.uniform(-1, 1, 3) * [1, 0, 1] + [0, 0.9, 0]
                      for s in subjects for q in sequences}
        self.turn = {k: rng.uniform(-0.2, 0.2) for k in self.start}
        # (J, 3) joint positions relative to the root, in the root's local frame, at rest.
        self.rest = rest_positions(TOTALCAPTURE_21.offsets, TOTALCAPTURE_21.parents)
        self.imu_joints = np.array(imu_joint_indices(TOTALCAPTURE_21))

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> dict:
        subject, sequence, frame = self.keys[int(i)]
        heading = self.turn[subject, sequence] * frame
        R_root = np.asarray(rotations.vertical_rotation(heading)) @ REST_ROOT_ROTATION
        root = self.start[subject, sequence] + np.array([0.03, 0.0, 0.02]) * frame
        joints = root + self.rest @ R_root.T
        q_root = np.asarray(rotations.matrix_to_quat_wxyz(R_root), np.float32)
        identity = np.tile(np.float32([1, 0, 0, 0]), (len(IMU_SITES), 1))
        return {
            "subject": np.int32(subject),
            "sequence": sequence.encode(),  # tfds gives text as bytes
            "frame": np.int32(frame),
            "num_frames": np.int32(self.num_frames),
            "volume": splat(joints, root),
            "volume_centre": root.astype(np.float32),
            "volume_extent": np.float32(EXTENT),
            "imu_quat_wxyz": np.tile(q_root, (len(IMU_SITES), 1)),
            "imu_acc": np.zeros((len(IMU_SITES), 3), np.float32),
            "imu_bone_wxyz": identity,
            "imu_ref_wxyz": identity,
            "joints": joints.astype(np.float32),
            "joint_quat_wxyz": np.tile(q_root, (TOTALCAPTURE_21.num_joints, 1)),
            "bone_offsets": TOTALCAPTURE_21.offsets.astype(np.float32),
            "volume_voxel_size": np.float32(EXTENT / VOLUME_SIZE),
            "camera_numbers": np.arange(1, 9, dtype=np.int32),
            "camera_intrinsics": np.tile(np.float32([500, 500, 240, 135]), (8, 1)),
            "camera_dist": np.zeros((8, 5), np.float32),
            "camera_R": np.tile(np.eye(3, dtype=np.float32), (8, 1, 1)),
            "camera_t": np.zeros((8, 3), np.float32),
            "camera_image_hw": np.int32([270, 480]),
        }


class FakeActionCapture:
    """A vision-only action dataset (the human36m builder's shape): ``FakeCapture``'s frames
    with the first ``num_joints`` joints, no IMU keys, four cameras, and each take's canonical
    ``action`` and ``subaction`` beside its file stem ``sequence`` (which, as in Human3.6M,
    differs from the action's name for some subjects)."""

    def __init__(self, subjects=(1, 5), takes=(("Walking", 1), ("Eating", 2)), num_frames=8,
                 num_joints=17, seed=0):
        self.stems = {(a, n): f"{'TakingPhoto' if a == 'Photo' else a} {n}" for a, n in takes}
        self.takes = {stem: take for take, stem in self.stems.items()}
        self.frames = FakeCapture(subjects, tuple(self.stems.values()), num_frames, seed)
        self.num_joints = num_joints

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict:
        example = self.frames[i]
        action, subaction = self.takes[example["sequence"].decode()]
        out = {k: v for k, v in example.items()
               if not k.startswith("imu_") and k not in ("bone_offsets", "joint_quat_wxyz")}
        out["joints"] = example["joints"][: self.num_joints]
        for key in ("camera_numbers", "camera_intrinsics", "camera_dist", "camera_R",
                    "camera_t"):
            out[key] = example[key][:4]
        return out | {"action": action.encode(), "subaction": np.int32(subaction)}


class FakeCrops:
    """The ``crops`` builder config's examples for the frames of ``frames`` (a FakeCapture or
    FakeActionCapture): ``num_views`` cameras on a 4 m circle looking at the middle of the walk,
    each frame's square crop around its volume centre (``side_m`` metres at the centre's depth)
    resized to ``crop_size`` pixels, with a bright disc at every joint in the crop, the
    joints' crop pixels (``tcjax.streams.heatmaps`` conventions: pixel centres at integers; the box
    ``(x0, y0, side)`` maps crop u to ``x0 − ½ + (u + ½)·side/S``) and their visibility."""

    def __init__(self, frames, num_views=4, crop_size=32, side_m=2.4, image_size=240):
        self.frames, self.crop_size, self.side_m = frames, crop_size, side_m
        self.cams = []
        for k in range(num_views):
            angle = 2 * np.pi * k / num_views + 0.3
            position = np.array([4 * np.sin(angle), 1.6, 4 * np.cos(angle)])
            R, t = look_at(position, np.array([0.0, 0.9, 0.0]))
            self.cams.append(make_camera(200.0, 200.0, image_size / 2, image_size / 2, R, t,
                                         width=image_size, height=image_size))

    def __len__(self) -> int:
        return len(self.frames)

    def _view(self, cam, joints, centre):
        uv, _ = (np.asarray(a, np.float64) for a in project(cam, joints))
        centre_uv, depth = (np.asarray(a, np.float64) for a in project(cam, centre[None]))
        side = float(cam.fx) * self.side_m / float(depth[0])
        x0, y0 = centre_uv[0] - side / 2 + 0.5
        box = np.array([x0, y0, side], np.float32)
        S = self.crop_size
        uv_crop = (uv - [x0, y0] + 0.5) * (S / side) - 0.5
        visible = np.all((uv_crop >= 0) & (uv_crop <= S - 1), axis=1)
        crop = np.zeros((S, S, 3), np.uint8)
        for (u, v), ok in zip(uv_crop, visible, strict=True):
            if ok:
                cv2.circle(crop, (round(u), round(v)), 1, (255, 255, 255), -1)
        return crop, box, uv_crop.astype(np.float32), visible

    def __getitem__(self, i: int) -> dict:
        example = self.frames[i]
        joints = np.asarray(example["joints"], np.float64)
        centre = np.asarray(example["volume_centre"], np.float64)
        views = [self._view(cam, joints, centre) for cam in self.cams]
        out = {k: v for k, v in example.items() if k != "volume"}
        out |= {
            "crops": np.stack([v[0] for v in views]),
            "crop_boxes": np.stack([v[1] for v in views]),
            "joints_2d_crop": np.stack([v[2] for v in views]),
            "joints_visible": np.stack([v[3] for v in views]),
        }
        return out | protocol.camera_arrays(self.cams)
