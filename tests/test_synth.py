"""tcjax.synth: a small synthetic capture written through the CLI, read back with the readers.

One capture (2 subjects × 2 takes × 16 frames at 160 × 90) is written once per module and checked
against what the generator meant, against the conventions the consumers use (tcjax.streams.imu,
tcjax.geometry.cameras.project on calibration.cal), and byte for byte against a second run.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tcjax.formats import totalcapture as tc
from tcjax.geometry import cameras, kinematics, rotations
from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21, imu_joint_indices
from tcjax.streams import imu
from tcjax.synth import __main__ as cli
from tcjax.synth import capture, imu_sim, motion, photometry, render, seeding
from tcjax.synth.motion import JOINT_LIMITS, SEQUENCES, Motion, Pose
from tcjax.synth.rig import make_rig
from tcjax.synth.subjects import FOOT_CAPSULES, make_subjects

ARGS = dict(subjects=2, frames=16, width=160, height=90, seed=3)
SEQS = ("walking1", "freestyle2")
CONFIG = capture.SynthConfig(sequences=SEQS, **ARGS)


def _cli(out: Path, **overrides) -> None:
    args = {**ARGS, **overrides}
    argv = [cli.PROGRAM, "--out", str(out), "--sequences", ",".join(SEQS), "--workers", "1",
            "--no-progress"]
    for k, v in args.items():
        argv += [f"--{k}", str(v)]
    assert cli.run(argv) == 0


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "capture"
    _cli(out)
    return out


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.asarray(rotations.rotation_geodesic_angle(Ra, Rb)))


def test_layout_is_complete_and_indexed(root):
    index = tc.index_capture(root)
    assert index.num_cameras == 8
    assert index.subjects == (1, 2)
    assert {e.sequence for e in index.sequences} == set(SEQS)
    for entry in index.sequences:
        assert set(entry.files) == set(tc.TEXT_STREAMS)
        assert sorted(entry.videos) == list(range(1, 9))
        assert sorted(entry.clean_plates) == list(range(1, 9))
        counts = entry.frame_counts
        assert counts["gt_pos"] == counts["gt_ori"] == counts["imu"] == counts["imu_aux"] == 16
        assert all(counts[f"cam{k}"] == 16 for k in range(1, 9))
        assert tc.video_fps(entry.video(1)) == pytest.approx(60.0)
    sheet = tc.read_clean_plate(root / "contact_sheet.png")  # any PNG reader will do
    assert sheet.shape == (2 * 90, 4 * 160, 3)


def test_calibration_matches_the_rig(root):
    written = tc.read_calibration(tc.calibration_path(root))
    meant = make_rig(160, 90, rng=seeding.stream(3, seeding.RIG))
    assert len(written) == len(meant) == 8
    for w, m in zip(written, meant, strict=True):
        assert (w.width, w.height) == (160, 90)
        for field in ("fx", "fy", "cx", "cy", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(w, field), getattr(m, field), rtol=1e-6, atol=1e-7)
        assert w.dist[0] != 0  # the radial term is there
        # Looking at the middle of the volume from 1.5-2.5 m height, ~5.5 m away.
        centre = np.asarray(cameras.camera_centre(w))
        assert 1.5 <= centre[1] <= 2.5 and 5.0 < np.hypot(centre[0], centre[2]) < 6.0
        uv, depth = cameras.project(w, np.array([[0.0, 1.0, 0.0]]))
        assert depth[0] > 0 and 0 < uv[0, 0] < 160 and 0 < uv[0, 1] < 90


def test_ground_truth_matches_the_generator(root):
    subjects = make_subjects(2, 3)
    for subject, seq in itertools.product(subjects, SEQS):
        pose = capture.take_pose(subject, seq, CONFIG)
        entry = tc.index_capture(root).get(subject.number, seq)
        pos = tc.read_vicon_positions(entry.path("gt_pos"))
        ori = tc.read_vicon_orientations(entry.path("gt_ori"))
        assert pos.names == ori.names == TOTALCAPTURE_21.names
        np.testing.assert_allclose(pos.joints_TxJx3, pose.positions_TxJx3, atol=1e-5)
        R = np.asarray(rotations.quat_wxyz_to_matrix(ori.quat_wxyz_TxJx4))
        assert _angle_deg(R, pose.R_global_TxJx3x3).max() < 1e-3
        # Rigid bones: lengths from the written positions are the subject's, in every frame.
        lengths = np.asarray(kinematics.bone_lengths(pos.joints_TxJx3, TOTALCAPTURE_21.parents))
        np.testing.assert_allclose(
            lengths[:, 1:],
            np.broadcast_to(subject.skeleton.bone_lengths()[1:], (16, 20)),
            atol=1e-4,
        )


def test_imu_files_match_the_simulation(root):
    subject = make_subjects(2, 3)[1]
    seq = SEQS[1]
    ids = (subject.number, capture.sequence_index(seq))
    rig = imu_sim.make_imu_rig(subject, seeding.stream(3, seeding.IMU_RIG, subject.number))
    pose = capture.take_pose(subject, seq, CONFIG)
    meant = imu_sim.simulate_imus(
        pose, rig, 60.0, CONFIG.noise, seeding.stream(3, seeding.IMU_READINGS, *ids)
    )
    entry = tc.index_capture(root).get(subject.number, seq)
    xsens = tc.read_xsens(entry.path("imu"))
    aux = tc.read_xsens_aux(entry.path("imu_aux"))
    assert xsens.names == aux.names == IMU_SITES
    np.testing.assert_array_equal(xsens.quat_wxyz_TxSx4, meant.q_imu_TxSx4)
    np.testing.assert_array_equal(xsens.acc_TxSx3, meant.acc_TxSx3)
    np.testing.assert_array_equal(aux.quat_wxyz_TxSx4, meant.q_imu_TxSx4)
    np.testing.assert_array_equal(aux.gyro_TxSx3, meant.gyro_TxSx3)
    np.testing.assert_array_equal(aux.mag_TxSx3, meant.mag_TxSx3)
    # The written calibration is near the truth, not equal to it (a calibration error).
    bone = tc.read_imu_calibration(entry.path("calib_imu_bone")).quat_wxyz_Sx4
    ref = tc.read_imu_calibration(entry.path("calib_imu_ref")).quat_wxyz_Sx4
    for written, truth, bound in (
        (bone, rig.q_bone_Sx4, CONFIG.noise.calib_bone_deg),
        (ref, rig.q_ref_Sx4, CONFIG.noise.calib_ref_deg),
    ):
        angle = _angle_deg(
            rotations.quat_wxyz_to_matrix(written), rotations.quat_wxyz_to_matrix(truth)
        )
        assert 0 < angle.min() and angle.max() <= bound + 1e-3


def test_imu_convention_reproduces_vicon_bone_orientations(root):
    """q_ref ⊗ q_imu ⊗ conj(q_bone) from the files ≈ the Vicon orientation of each bone's start
    joint, within the simulated errors (every term of ``CONFIG.noise`` on) — and not exactly.
    The bound sums every term's bound (about 27° for these 16 frames, most of it the soft-tissue
    and calibration terms), so it fails for a convention error (tens of degrees, up to 180°) or a
    term that outgrows its bound; tests/test_imu_noise.py checks each term against its own."""
    bound = CONFIG.noise.orientation_error_bound_deg(16 / 60.0)
    joints = list(imu_joint_indices(TOTALCAPTURE_21))
    errors = []
    for entry in tc.index_capture(root).sequences:
        q_imu = tc.read_xsens(entry.path("imu")).quat_wxyz_TxSx4
        q_bone = tc.read_imu_calibration(entry.path("calib_imu_bone")).quat_wxyz_Sx4
        q_ref = tc.read_imu_calibration(entry.path("calib_imu_ref")).quat_wxyz_Sx4
        R_imu = np.asarray(imu.bone_orientations(q_imu, q_bone, q_ref))
        ori = tc.read_vicon_orientations(entry.path("gt_ori")).quat_wxyz_TxJx4
        R_vicon = np.asarray(rotations.quat_wxyz_to_matrix(ori))[:, joints]
        errors.append(_angle_deg(R_imu, R_vicon))
    errors = np.concatenate(errors)
    assert errors.max() <= bound
    assert np.median(errors) > 0.1  # the noise and calibration error are really there


def _foreground(frame: np.ndarray, plate: np.ndarray, threshold: int = 30) -> np.ndarray:
    return np.abs(frame.astype(np.int16) - plate).max(axis=-1) > threshold


def test_joints_project_onto_foreground_pixels(root):
    rig = tc.read_calibration(tc.calibration_path(root))
    on_body, on_random, total = 0, 0, 0
    rng = np.random.default_rng(0)
    for entry in tc.index_capture(root).sequences:
        joints = tc.read_vicon_positions(entry.path("gt_pos")).joints_TxJx3
        for k, cam in enumerate(rig, start=1):
            video = tc.read_video(entry.video(k))
            plate = tc.read_clean_plate(entry.clean_plates[k])
            for f in (0, 8, 15):
                fg = _foreground(video[f], plate)
                uv, depth = cameras.project(cam, joints[f])
                px = np.round(np.asarray(uv)).astype(int)
                inside = (px[:, 0] >= 0) & (px[:, 0] < 160) & (px[:, 1] >= 0) & (px[:, 1] < 90)
                inside &= np.asarray(depth) > 0
                on_body += fg[px[inside, 1], px[inside, 0]].sum()
                total += inside.sum()
                on_random += fg[rng.integers(0, 90, 21), rng.integers(0, 160, 21)].sum()
    assert total > 0.9 * len(SEQS) * 2 * 8 * 3 * 21  # the bodies are in view
    assert on_body / total > 0.95
    assert on_random / total < 0.2  # the test would notice a video that is all "foreground"


def test_same_seed_same_bytes_other_seed_other_bytes(root, tmp_path):
    again = tmp_path / "again"
    _cli(again)
    files = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    assert sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file()) == files
    for rel in files:
        assert (root / rel).read_bytes() == (again / rel).read_bytes(), rel
    # ... and the seed is used: another seed gives another rig and other motions.
    other = dataclasses.replace(CONFIG, seed=4)
    rig3 = make_rig(160, 90, rng=seeding.stream(3, seeding.RIG))
    rig4 = make_rig(160, 90, rng=seeding.stream(4, seeding.RIG))
    assert not np.allclose(rig3[0].R, rig4[0].R)
    subject = make_subjects(1, 3)[0]
    pose3, pose4 = (
        capture.take_pose(subject, SEQS[0], CONFIG),
        capture.take_pose(subject, SEQS[0], other),
    )
    assert np.abs(pose3.positions_TxJx3 - pose4.positions_TxJx3).max() > 0.05


def test_subjects_differ():
    subjects = make_subjects(5, 0)
    assert subjects[0].stature_m != make_subjects(5, 1)[0].stature_m
    for a, b in itertools.combinations(subjects, 2):
        assert np.abs(a.skeleton.bone_lengths() - b.skeleton.bone_lengths()).max() > 0.005
        assert abs(a.girth - b.girth) > 0.03 and abs(a.scale - b.scale) > 0.015
    statures = [s.stature_m for s in subjects]
    assert 1.5 < min(statures) and max(statures) < 2.05
    # Subject n does not depend on how many subjects are made.
    np.testing.assert_array_equal(
        make_subjects(2, 0)[1].skeleton.offsets, subjects[1].skeleton.offsets
    )


@pytest.fixture(scope="module")
def motions() -> dict[str, Motion]:
    # 20 s takes: long enough for each ROM take to sweep its whole list of joints.
    rng = seeding.stream(0, seeding.MOTION, 1)
    return {seq: motion.make_motion(seq, 1200, 60.0, rng) for seq in SEQUENCES}


def test_motion_within_limits_and_smooth(motions):
    for seq, m in motions.items():
        a = m.angles_TxJx3
        assert np.all(a >= JOINT_LIMITS.lower_Jx3 - 1e-9) and np.all(
            a <= JOINT_LIMITS.upper_Jx3 + 1e-9
        ), seq
        # At 60 Hz, human rates: below 10°/frame (600°/s) and 1.5°/frame² (5400°/s²); a jump
        # or a kink in any trajectory would break the second bound.
        assert np.abs(np.diff(a, axis=0)).max() < np.deg2rad(10), seq
        assert np.abs(np.diff(a, 2, axis=0)).max() < np.deg2rad(1.5), seq
        assert np.abs(np.diff(m.heading_T, 2)).max() < np.deg2rad(1.5), seq
        assert np.abs(np.diff(m.heading_T)).max() * 60 < np.deg2rad(300), seq  # turn rate
        speed = np.linalg.norm(np.diff(m.root_xz_Tx2, axis=0), axis=-1) * 60
        assert speed.max() < 2.0, seq
        assert np.abs(m.root_xz_Tx2).max() < motion.CAPTURE_HALF_EXTENT_M - 0.15, seq
    # Walking walks, ROM stays on the spot.
    assert (
        np.linalg.norm(np.diff(motions["walking1"].root_xz_Tx2, axis=0), axis=-1).mean() * 60 > 0.5
    )
    assert np.ptp(motions["rom1"].root_xz_Tx2, axis=0).max() == 0


def test_rom_sweeps_each_joint_through_its_range(motions):
    span = np.ptp(np.concatenate([motions[f"rom{k}"].angles_TxJx3 for k in (1, 2, 3)]), axis=0)
    full = JOINT_LIMITS.upper_Jx3 - JOINT_LIMITS.lower_Jx3
    assert np.all(span >= 0.8 * full)


def test_every_heading_occurs(motions):
    heading = np.concatenate([m.heading_T for m in motions.values()])
    bins = np.floor((heading % (2 * np.pi)) / (np.pi / 6)).astype(int)
    assert set(bins) == set(range(12))


def test_feet_on_the_floor(motions):
    subject = make_subjects(1, 0)[0]
    for seq in ("walking2", "freestyle3", "rom2"):
        pose = motion.pose_on_floor(motions[seq], subject.skeleton, subject.body)
        a, b = motion.capsule_endpoints(pose.R_global_TxJx3x3, pose.positions_TxJx3, subject.body)
        feet = list(FOOT_CAPSULES)
        r = subject.body.radius_K[feet]
        lowest = np.minimum(a[:, feet, 1], b[:, feet, 1]) - r
        assert np.abs(lowest.min(axis=1)).max() < 0.03, seq
        body_low = np.minimum(a[..., 1], b[..., 1]) - subject.body.radius_K
        assert body_low.min() > -0.05, seq
        # The whole body stays in the ~4 x 4 m capture area.
        assert np.abs(pose.positions_TxJx3[..., [0, 2]]).max() < motion.CAPTURE_HALF_EXTENT_M, seq


@jax.jit
def _ray_cast_all(rays_3xHxW, a_cam_TxKx3, b_cam_TxKx3, radius_K, light):
    """Every capsule against every pixel (no patches): packed keys (T, K, H, W)."""
    rays = (rays_3xHxW[0], rays_3xHxW[1], rays_3xHxW[2])
    ids = jnp.arange(a_cam_TxKx3.shape[1])

    def one(a, b, r, k):
        return render.capsule_keys(rays, a, b, r, light, k)

    per_capsule = jax.vmap(one, in_axes=(0, 0, 0, 0))
    return jax.vmap(per_capsule, in_axes=(0, 0, None, None))(
        a_cam_TxKx3, b_cam_TxKx3, radius_K, ids
    )


def _capture_takes():
    """The takes of CONFIG as write_capture poses them: (subject, a_TxKx3, b_TxKx3) each."""
    subjects = make_subjects(CONFIG.subjects, CONFIG.seed)
    takes = []
    for subject, seq in itertools.product(subjects, SEQS):
        pose = capture.take_pose(subject, seq, CONFIG)
        a, b = motion.capsule_endpoints(pose.R_global_TxJx3x3, pose.positions_TxJx3, subject.body)
        takes.append((subject, a, b))
    return takes


def _keys_everywhere(cam, a, b, radius):
    cam_a = np.asarray(cameras.world_to_camera(cam, a.reshape(-1, 3))).reshape(a.shape)
    cam_b = np.asarray(cameras.world_to_camera(cam, b.reshape(-1, 3))).reshape(b.shape)
    rays = jnp.asarray(render.camera_rays(cam))
    light = np.asarray(cam.R @ render.LIGHT_DIRECTION, np.float32)
    return np.asarray(_ray_cast_all(rays, cam_a, cam_b, np.asarray(radius, np.float32), light))


def test_patches_hold_every_pixel_of_their_capsule():
    """Tight plan (sizes not rounded up): each capsule's pixels, found by casting every ray of
    the image, lie inside its patch and inside the body crop."""
    rig = make_rig(160, 90, rng=seeding.stream(3, seeding.RIG))
    takes = _capture_takes()
    plan = render.plan_render(rig, [(a, b, s.body.radius_K) for s, a, b in takes], multiple=1)
    size = plan.patch_sizes
    checked = 0
    for cam in rig[:3]:
        for subject, a, b in takes[:2]:
            lo, _, visible = render.capsule_boxes(cam, a, b, subject.body.radius_K)
            crop, patch = render.place_patches(plan, lo, visible)
            hit = _keys_everywhere(cam, a, b, subject.body.radius_K) != render.EMPTY
            rows, cols = np.arange(90)[:, None], np.arange(160)[None, :]
            for t, k in itertools.product(range(len(a)), range(a.shape[1])):
                r0, c0 = crop[t] + patch[t, k]
                inside = (rows >= r0) & (rows < r0 + size[k]) & (cols >= c0) & (cols < c0 + size[k])
                assert not (hit[t, k] & ~inside).any(), (t, k)
                checked += hit[t, k].sum()
    assert checked > 1000


def test_rendered_body_is_the_nearest_capsule_everywhere():
    """The renderer (patches, crop, z-buffer) against a brute-force cast of every capsule through
    every pixel: same silhouette, and each pixel shows the nearest capsule (occlusion)."""
    rig = make_rig(160, 90, rng=seeding.stream(3, seeding.RIG))
    takes = _capture_takes()
    plan = render.plan_render(rig, [(a, b, s.body.radius_K) for s, a, b in takes])
    subject, a, b = takes[1]
    K = a.shape[1]
    albedo = np.stack([np.full(3, 40.0 + 10 * k) for k in range(K)])  # one grey level per capsule
    appearance = render.BodyAppearance(subject.body.radius_K, albedo)
    lighting = photometry.make_lighting(
        np.random.default_rng(0),
        np.ones(len(a)),
        60.0,
        160,
        90,
        noise_sigma=0.0,
        exposure_sigma=0.0,
    )
    plate = np.zeros((90, 160, 3), np.uint8)
    occluded = 0
    for cam in rig[:2]:
        frames = np.stack(
            list(render.render_camera(cam, plan, plate, lighting, appearance, a, b, CONFIG.batch))
        )
        keys = _keys_everywhere(cam, a, b, subject.body.radius_K)
        nearest = keys.min(axis=1)
        np.testing.assert_array_equal(frames.any(-1), nearest != render.EMPTY)
        capsule = (nearest >> 8) & 31
        shade = (nearest & 255) / 255.0
        expected = np.clip(albedo[np.minimum(capsule, K - 1), 0] * shade + 0.5, 0, 255).astype(int)
        body = nearest != render.EMPTY
        assert np.abs(frames[..., 0].astype(int) - expected)[body].max() <= 1
        occluded += ((keys != render.EMPTY).sum(axis=1) > 1).sum()
    assert occluded > 100  # capsules really overlap, so the z-buffer was exercised


def _still_pose(T: int, R_root: np.ndarray, root_TxJ3=None) -> Pose:
    J = TOTALCAPTURE_21.num_joints
    R = np.broadcast_to(R_root, (T, J, 3, 3)).astype(np.float32)
    p = np.zeros((T, J, 3), np.float32) if root_TxJ3 is None else root_TxJ3
    return Pose(R, p.astype(np.float32))


def test_imu_physics_without_noise():
    """Still sensors read gravity (+9.81 up) and no rotation; a steady turn about +y reads its
    rate; the magnetometer reads the fixed field; positions accelerating read that too."""
    quiet = imu_sim.ImuNoise(**{f.name: 0.0 for f in dataclasses.fields(imu_sim.ImuNoise)})
    subject = make_subjects(1, 0)[0]
    rig = imu_sim.make_imu_rig(subject, np.random.default_rng(1))
    T, fps = 16, 60.0
    R_strap = np.asarray(rotations.quat_wxyz_to_matrix(rig.q_bone_Sx4))
    still = imu_sim.simulate_imus(
        _still_pose(T, np.eye(3)), rig, fps, quiet, np.random.default_rng(2)
    )
    R_s = R_strap  # sensor → world while the bones are at identity
    np.testing.assert_allclose(
        np.einsum("sij,tsj->tsi", R_s, still.acc_TxSx3),
        np.broadcast_to([0, 9.81, 0], (T, 13, 3)),
        atol=1e-3,
    )
    np.testing.assert_allclose(still.gyro_TxSx3, 0, atol=1e-4)
    np.testing.assert_allclose(
        np.einsum("sij,tsj->tsi", R_s, still.mag_TxSx3),
        np.broadcast_to(rig.magnetic_field_3, (T, 13, 3)),
        atol=1e-4,
    )
    # The convention: q_ref ⊗ q_imu ⊗ conj(q_bone) is the bone rotation (identity here).
    R_bone = np.asarray(imu.bone_orientations(still.q_imu_TxSx4, rig.q_bone_Sx4, rig.q_ref_Sx4))
    np.testing.assert_allclose(R_bone, np.broadcast_to(np.eye(3), R_bone.shape), atol=1e-5)

    rate = 1.5  # rad/s about world +y
    turning = np.asarray(rotations.vertical_rotation(rate * np.arange(T) / fps))
    turn = imu_sim.simulate_imus(
        _still_pose(T, turning[:, None]), rig, fps, quiet, np.random.default_rng(2)
    )
    np.testing.assert_allclose(np.linalg.norm(turn.gyro_TxSx3, axis=-1), rate, rtol=1e-3)

    accel = 2.0  # m/s² along world x, whole body
    p = np.zeros((T, TOTALCAPTURE_21.num_joints, 3))
    p[..., 0] = 0.5 * accel * (np.arange(T)[:, None] / fps) ** 2
    pushed = imu_sim.simulate_imus(
        _still_pose(T, np.eye(3), p), rig, fps, quiet, np.random.default_rng(2)
    )
    np.testing.assert_allclose(
        np.einsum("sij,tsj->tsi", R_s, pushed.acc_TxSx3),
        np.broadcast_to([accel, 9.81, 0], (T, 13, 3)),
        atol=2e-2,
    )


def test_bad_arguments_are_named(capsys):
    with pytest.raises(ValueError, match="sequences"):
        capture.SynthConfig(sequences=("jogging1",))
    with pytest.raises(ValueError, match="even sizes"):
        capture.SynthConfig(width=240, height=135)  # mp4 would crop to 134 rows
    with pytest.raises(ValueError, match="sequence"):
        motion.make_motion("rom4", 10, 60.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="num_subjects"):
        make_subjects(0, 0)
    assert cli.run([cli.PROGRAM, "--out", "x", "--sequences", "walking9"]) == 2
    assert "--sequences=walking9: unknown sequences ['walking9']" in capsys.readouterr().err
    assert cli.run([cli.PROGRAM, "--out", "x", "--frames", "many"]) == 2
    assert "--frames" in capsys.readouterr().err
    assert cli.run([cli.PROGRAM, "--sequences", "rom1"]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli.run([cli.PROGRAM, "--out", "x", "--cameras", "0"]) == 2
    assert "--cameras" in capsys.readouterr().err
    cam = make_rig(32, 18, rng=np.random.default_rng(0), num_cameras=1)[0]
    plan = render.RenderPlan(32, 18, (18, 32), (((0,), 8),))
    lighting = photometry.make_lighting(np.random.default_rng(0), np.ones(2), 60.0, 32, 18)
    appearance = render.BodyAppearance(np.ones(1), np.ones((1, 3)))
    with pytest.raises(ValueError, match="plate"):
        next(
            render.render_camera(
                cam,
                plan,
                np.zeros((9, 9, 3), np.uint8),
                lighting,
                appearance,
                np.zeros((2, 1, 3)),
                np.zeros((2, 1, 3)),
            )
        )
