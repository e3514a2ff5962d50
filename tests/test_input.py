"""tcjax.data.input: the frame cache, look-back windows, hold-out, records and rotation
augmentation."""

from __future__ import annotations

import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import demo
from tcjax.data import input as tcinput
from tcjax.data import protocol
from tcjax.geometry import rotations
from tcjax.streams import imu, pvh
from tcjax.training import stages
from tcjax.util import files
from tests.fake_capture import EXTENT, VOLUME_SIZE, FakeCapture


@pytest.fixture(scope="module")
def cached(tmp_path_factory) -> tuple[FakeCapture, tcinput.FrameArrays]:
    source = FakeCapture(subjects=(1, 2), sequences=("walking1", "acting1"), num_frames=9)
    frames = tcinput.FrameArrays(tmp_path_factory.mktemp("cache"))
    tcinput.cache_frames(source, frames, batch_size=5)
    return source, frames


def test_cache_holds_every_frame_in_source_order(cached):
    source, frames = cached
    index = frames.index()
    assert len(frames) == len(source) == 36
    for i in (0, 7, 35):
        subject, sequence, frame = source.keys[i]
        assert (index.subject[i], index.sequence[i], index.frame[i]) == (subject, sequence, frame)
        np.testing.assert_array_equal(frames["joints"][i], source[i]["joints"])
        np.testing.assert_array_equal(frames["centre"][i], source[i]["volume_centre"])


def test_cache_is_not_redone(cached):
    source, frames = cached
    before = (frames.directory / "frame.npy").stat().st_mtime_ns
    tcinput.cache_frames(source, frames)
    assert (frames.directory / "frame.npy").stat().st_mtime_ns == before


def test_a_cache_of_other_data_is_refused(cached):
    _, frames = cached
    with pytest.raises(ValueError, match=r"cache holds 36 frames, the source has 8: it was made "
                       r"from other data\. Delete .* to cache this source afresh"):
        tcinput.cache_frames(FakeCapture(subjects=(3,), num_frames=4), frames)


class _Numbers:
    """Records {"x": i}: which record landed where is then visible in a batch."""

    def __len__(self):
        return 10

    def __getitem__(self, i):
        return {"x": np.int64(i)}


def test_training_batches_are_a_function_of_the_step():
    batches = tcinput.training_batches(_Numbers(), (), batch_size=5, seed=3)
    first = [next(batches)["x"] for _ in range(6)]
    # Each epoch (two batches) holds every record once, and epochs are shuffled differently.
    for epoch in range(3):
        assert sorted(np.concatenate(first[2 * epoch: 2 * epoch + 2])) == list(range(10))
    assert not np.array_equal(np.concatenate(first[:2]), np.concatenate(first[2:4]))
    resumed = tcinput.training_batches(_Numbers(), (), batch_size=5, seed=3, start=3)
    for want in first[3:]:
        np.testing.assert_array_equal(next(resumed)["x"], want)
    other = tcinput.training_batches(_Numbers(), (), batch_size=5, seed=4)
    assert not np.array_equal(next(other)["x"], first[0])


def test_ordered_batches_keep_source_order_and_the_short_tail():
    xs = [b["x"] for b in tcinput.ordered_batches(_Numbers(), (), batch_size=4)]
    assert [len(x) for x in xs] == [4, 4, 2]
    np.testing.assert_array_equal(np.concatenate(xs), np.arange(10))


def test_frame_arrays_pickle_as_paths(cached):
    _, frames = cached
    joints = frames["joints"]
    joints[0]  # opens the memory map
    blob = pickle.dumps(joints)
    assert len(blob) < 500
    np.testing.assert_array_equal(pickle.loads(blob)[:], joints[:])


def test_windows_never_cross_sequences_and_end_at_their_frame(cached):
    _, frames = cached
    index = frames.index()
    rows = tcinput.window_rows(index, look_back=5)
    assert rows.shape == (36, 5)
    np.testing.assert_array_equal(rows[:, -1], np.arange(36))
    for i in range(36):
        w = rows[i]
        assert np.all(index.subject[w] == index.subject[i])
        assert np.all(index.sequence[w] == index.sequence[i])
        # Oldest first, consecutive frames, the sequence's first frame repeated near its start.
        expected = np.maximum(index.frame[i] - np.arange(4, -1, -1), 0)
        np.testing.assert_array_equal(index.frame[w], expected)


def test_windows_respect_segments(cached):
    _, frames = cached
    index = frames.index()
    held_out = tcinput.holdout_mask(index, frames["num_frames"][:], 0.25)
    rows = tcinput.window_rows(index, look_back=5, segment=held_out)
    assert np.all(held_out[rows] == held_out[:, None])
    first_held = index.frame[held_out].min()
    assert np.all(index.frame[rows[held_out]] >= first_held)


def test_holdout_takes_the_end_of_every_sequence(cached):
    _, frames = cached
    index = frames.index()
    held_out = tcinput.holdout_mask(index, frames["num_frames"][:], 0.25)
    # 9 frames per sequence: frames 7 and 8 (>= ceil(0.75 * 9) = 7) of each of the 4 sequences.
    assert held_out.sum() == 8
    assert set(index.frame[held_out]) == {7, 8}
    with pytest.raises(ValueError, match="fraction"):
        tcinput.holdout_mask(index, frames["num_frames"][:], 1.0)


def test_window_source_is_relative_to_the_last_frame_centre(cached, tmp_path):
    _, frames = cached
    index = frames.index()
    stream = np.random.default_rng(0).normal(size=frames["joints"].shape).astype(np.float32)
    files.write_npy(tmp_path / "stream.npy", stream)
    rows = tcinput.window_rows(index, look_back=3)
    source = tcinput.WindowSource(frames, [tcinput.NpyArray(tmp_path / "stream.npy")], rows)
    record = source[11]
    centre = frames["centre"][11]
    assert record["inputs"].shape == (3, 1, 21, 3)
    np.testing.assert_allclose(record["inputs"][:, 0] + centre, stream[rows[11]], atol=1e-6)
    np.testing.assert_allclose(record["targets"] + centre, frames["joints"][11], atol=1e-6)
    files.write_npy(tmp_path / "short.npy", stream[:3])
    with pytest.raises(ValueError, match=r"streams\[0\]"):
        tcinput.WindowSource(frames, [tcinput.NpyArray(tmp_path / "short.npy")], rows)


def test_the_fake_capture_keeps_to_the_dataset_spec():
    spec = protocol.example_spec("pvh", num_cameras=8)
    example = FakeCapture(num_frames=2)[0]
    assert set(example) == set(spec) | {"sequence"}
    for key, (shape, dtype) in spec.items():
        assert (np.shape(example[key]), np.asarray(example[key]).dtype) == (shape, dtype), key


def test_check_example_names_the_bad_key():
    example = FakeCapture(num_frames=2)[0]
    tcinput.check_example(example)
    bad = dict(example, imu_quat_wxyz=np.zeros((12, 4), np.float32))
    with pytest.raises(ValueError, match=r"imu_quat_wxyz.*\(13, 4\).*\(12, 4\)"):
        tcinput.check_example(bad)
    with pytest.raises(ValueError, match="missing key 'joints'"):
        tcinput.check_example({k: v for k, v in example.items() if k != "joints"})


def test_volume_record_targets_are_relative_to_the_centre():
    example = FakeCapture(num_frames=2)[1]
    record = tcinput.VolumeRecord().map(example)
    np.testing.assert_allclose(record["targets"] + example["volume_centre"], example["joints"],
                               atol=1e-6)
    assert record["volume"].dtype == np.uint8


def test_imu_stream_reproduces_a_rest_pose_under_a_turning_root(cached):
    # The fake capture's performer holds the rest pose with its root at the volume centre and
    # identity IMU calibration, so the FK solve must give back the ground truth exactly.
    _, frames = cached
    np.testing.assert_allclose(imu.imu_estimates(frames, chunk=16, placement="root"),
                               frames["joints"][:], atol=1e-5)


def test_imu_stream_placed_by_its_joint_mean(cached):
    """The default placement puts the mean of the joints at the volume centre and moves the
    pose rigidly: the same shape as the root placement, shifted."""
    _, frames = cached
    at_root = imu.imu_estimates(frames, chunk=16, placement="root")
    at_mean = imu.imu_estimates(frames, chunk=16)
    centre = frames["centre"][:]
    np.testing.assert_allclose(at_mean.mean(axis=1), centre, atol=1e-5)
    shift = at_mean - at_root
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-5)
    assert np.linalg.norm(shift[:, 0], axis=-1).min() > 0.01  # the Hips are not the middle
    with pytest.raises(ValueError, match="placement: expected one of"):
        imu.imu_estimates(frames, placement="hips")


def test_a_lost_sensor_leaves_the_other_joints_placed(cached):
    """A NaN sensor (the left lower leg's) makes only the joints below it NaN; the joint mean of
    the rest still sits at the centre, so the frame keeps its finite joints."""
    from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21

    _, frames = cached
    rows = slice(0, 4)
    args = [np.array(frames[k][rows]) for k in
            ("imu_quat_wxyz", "imu_bone_wxyz", "imu_ref_wxyz", "centre", "bone_offsets")]
    args[0][0, IMU_SITES.index("L_LowLeg")] = np.nan
    out = np.asarray(imu._imu_solver(TOTALCAPTURE_21, "joint_mean")(*args))
    lost = ~np.isfinite(out[0]).all(axis=-1)
    assert lost[TOTALCAPTURE_21.index("LeftFoot")] and 0 < lost.sum() < len(lost) // 2
    np.testing.assert_allclose(out[0][~lost].mean(axis=0), args[3][0], atol=1e-5)
    assert np.isfinite(out[1:]).all()


def _blob(centre_3: np.ndarray, size: int = VOLUME_SIZE, extent: float = EXTENT) -> np.ndarray:
    """A Gaussian blob (σ = 1 voxel) at ``centre_3`` metres from the grid centre."""
    voxel = extent / size
    axis = (np.arange(size) - (size - 1) / 2) * voxel
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    return np.exp(-np.sum((grid - centre_3) ** 2, axis=-1) / (2 * voxel**2)).astype(np.float32)


def _centroid(volume: np.ndarray, size: int = VOLUME_SIZE, extent: float = EXTENT) -> np.ndarray:
    axis = (np.arange(size) - (size - 1) / 2) * (extent / size)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    return np.einsum("ijkc,ijk->c", grid, volume) / volume.sum()


def test_rotation_turns_volume_and_targets_together():
    targets_Bx1x3 = np.array([[[0.4, 0.2, 0.1]], [[-0.3, -0.5, 0.35]], [[0.0, 0.3, -0.45]]],
                             np.float32)
    volume = np.stack([_blob(t[0]) for t in targets_Bx1x3])
    theta = np.array([1.0, 2.5, -2.0], np.float32)
    rotated_volume, rotated_targets = pvh.rotate_about_vertical(
        jnp.asarray(volume), jnp.asarray(targets_Bx1x3), jnp.asarray(theta))
    voxel = EXTENT / VOLUME_SIZE
    for b in range(3):
        np.testing.assert_allclose(_centroid(np.asarray(rotated_volume[b])),
                                   rotated_targets[b, 0], atol=0.1 * voxel)
        # The vertical coordinate is kept, the horizontal ones turn.
        assert abs(rotated_targets[b, 0, 1] - targets_Bx1x3[b, 0, 1]) < 1e-6
        assert np.linalg.norm(rotated_targets[b, 0] - targets_Bx1x3[b, 0]) > 0.2
    np.testing.assert_allclose(rotated_targets[0, 0],
                               np.asarray(rotations.vertical_rotation(1.0)) @ targets_Bx1x3[0, 0],
                               atol=1e-6)


def test_a_shift_moves_volume_and_targets_together_in_metres():
    # Two voxel sizes in one batch: the same shift in metres is a different number of voxels.
    targets_Bx1x3 = np.array([[[0.2, 0.1, -0.1]], [[-0.1, 0.2, 0.15]]], np.float32)
    extents = (EXTENT, 1.5 * EXTENT)
    volume = np.stack([_blob(t[0], extent=e) for t, e in zip(targets_Bx1x3, extents, strict=True)])
    voxel_m_B = np.array([e / VOLUME_SIZE for e in extents], np.float32)
    theta = np.array([0.0, 1.2], np.float32)
    shift_Bx3_m = np.array([[0.15, -0.1, 0.05], [-0.12, 0.15, 0.1]], np.float32)
    moved_volume, moved_targets = pvh.rotate_about_vertical(
        jnp.asarray(volume), jnp.asarray(targets_Bx1x3), jnp.asarray(theta),
        shift_Bx3_m=jnp.asarray(shift_Bx3_m), voxel_m_B=jnp.asarray(voxel_m_B))
    for b, extent in enumerate(extents):
        R = np.asarray(rotations.vertical_rotation(theta[b]))
        np.testing.assert_allclose(moved_targets[b, 0], R @ targets_Bx1x3[b, 0] + shift_Bx3_m[b],
                                   atol=1e-6)
        np.testing.assert_allclose(_centroid(np.asarray(moved_volume[b]), extent=extent),
                                   moved_targets[b, 0], atol=0.1 * voxel_m_B[b])
    with pytest.raises(ValueError, match="voxel_m_B: give it"):
        pvh.rotate_about_vertical(jnp.asarray(volume), jnp.asarray(targets_Bx1x3),
                                  jnp.asarray(theta), shift_Bx3_m=jnp.asarray(shift_Bx3_m))


def test_a_scale_about_the_floor_keeps_the_feet_on_it():
    # A blob at a joint 1.0 m above the floor and one at a foot 0.05 m above it, in a volume
    # whose centre is 1.1 m up: scaled by 0.9 about the floor, the joint comes down to 0.9 m,
    # the foot to 0.045 m, and the volume's blobs move with them.
    extent = 2.4
    floor_y = -1.1  # the floor relative to the centre
    targets_Bx2x3 = np.array([[[0.2, 1.0 + floor_y, 0.1], [0.1, 0.05 + floor_y, -0.1]]] * 2,
                             np.float32)
    volumes = np.stack([_blob(t[0], extent=extent) for t in targets_Bx2x3])
    scale_B = np.array([0.9, 1.1], np.float32)
    theta = np.array([0.0, 0.7], np.float32)
    voxel_m_B = np.full(2, extent / VOLUME_SIZE, np.float32)
    moved_volume, moved_targets = pvh.rotate_about_vertical(
        jnp.asarray(volumes), jnp.asarray(targets_Bx2x3), jnp.asarray(theta),
        voxel_m_B=jnp.asarray(voxel_m_B), scale_B=jnp.asarray(scale_B),
        floor_y_m_B=jnp.full(2, floor_y, jnp.float32))
    for b in range(2):
        height_above_floor = np.asarray(moved_targets[b, :, 1]) - floor_y
        np.testing.assert_allclose(height_above_floor, scale_B[b] * np.array([1.0, 0.05]),
                                   atol=1e-6)
        R = np.asarray(rotations.vertical_rotation(theta[b]))
        horizontal = scale_B[b] * (R @ targets_Bx2x3[b, 0])
        np.testing.assert_allclose(np.asarray(moved_targets[b, 0])[[0, 2]], horizontal[[0, 2]],
                                   atol=1e-6)
        np.testing.assert_allclose(_centroid(np.asarray(moved_volume[b]), extent=extent),
                                   moved_targets[b, 0], atol=0.15 * voxel_m_B[b])
    with pytest.raises(ValueError, match="scale_B, floor_y_m_B: give both"):
        pvh.rotate_about_vertical(jnp.asarray(volumes), jnp.asarray(targets_Bx2x3),
                                  jnp.asarray(theta), voxel_m_B=jnp.asarray(voxel_m_B),
                                  scale_B=jnp.asarray(scale_B))


def test_the_convnets_augmentation_shifts_within_its_range_and_only_when_asked():
    config = demo.get_config("runlocal")
    config.pvh.rotate, config.pvh.scale_jitter, config.pvh.shift_m = False, 0.0, (0.1, 0.0, 0.1)
    records = [tcinput.VolumeRecord().map(FakeCapture(num_frames=8)[i]) for i in range(8)]
    batch = {k: jnp.asarray(np.stack([r[k] for r in records])) for k in records[0]}
    augmented = stages.pvh_task(config.pvh, 21).augment(batch, jax.random.key(0))
    offset_Bx21x3 = np.asarray(augmented["targets"] - batch["targets"])
    # No turn: every joint of a frame moves by the same offset, each axis within ±shift_m
    # (none vertically).
    np.testing.assert_allclose(offset_Bx21x3, offset_Bx21x3[:, :1].repeat(21, axis=1), atol=1e-6)
    horizontal = np.abs(offset_Bx21x3[..., [0, 2]])
    assert horizontal.max() <= 0.1 and horizontal.max() > 0.02
    np.testing.assert_allclose(offset_Bx21x3[..., 1], 0.0, atol=1e-6)
    config.pvh.shift_m = (0.0, 0.0, 0.0)
    assert stages.pvh_task(config.pvh, 21).augment is None  # neither turn, scale nor shift
    # A scale alone: heights above the floor scale by one factor per frame, in the range.
    config.pvh.scale_jitter = 0.1
    augmented = stages.pvh_task(config.pvh, 21).augment(batch, jax.random.key(1))
    above_floor = np.asarray(batch["targets"][..., 1] - batch["floor_y_m"][:, None])
    ratio_Bx21 = (np.asarray(augmented["targets"][..., 1] - batch["floor_y_m"][:, None])
                  / above_floor)
    np.testing.assert_allclose(ratio_Bx21, ratio_Bx21[:, :1].repeat(21, axis=1), rtol=1e-4)
    assert np.all(np.abs(ratio_Bx21 - 1) <= 0.1 + 1e-6) and np.abs(ratio_Bx21 - 1).max() > 0.01


def _slab(angle: float, size: int = 30, rows: tuple[int, int] = (12, 20), long: float = 7.0,
          short: float = 2.5) -> np.ndarray:
    """A volume (D, H, W) holding a horizontal ellipse (semi-axes ``long`` and ``short`` voxels)
    whose long axis is at ``angle`` from world x towards z, in height rows ``rows``."""
    c = (size - 1) / 2
    x, y, z = np.meshgrid(*[np.arange(size) - c] * 3, indexing="ij")
    along = x * np.cos(angle) + z * np.sin(angle)
    across = -x * np.sin(angle) + z * np.cos(angle)
    inside = (along / long) ** 2 + (across / short) ** 2 <= 1
    height = (y + c >= rows[0]) & (y + c < rows[1])
    return (inside & height).astype(np.float32)


def test_principal_heading_finds_the_torsos_axis_and_follows_a_turn():
    voxel_B = jnp.full((1,), 0.08)
    for angle in (0.0, 0.4, -1.1, 1.5):
        theta = float(pvh.principal_heading(jnp.asarray(_slab(angle))[None], voxel_B)[0])
        # Defined modulo π, in (−π/2, π/2].
        assert -np.pi / 2 < theta <= np.pi / 2
        assert abs(np.angle(np.exp(2j * (theta - angle)))) / 2 < 0.03, (angle, theta)
        turned = pvh.rotate_volume_about_vertical(_slab(angle), theta)
        assert abs(float(pvh.principal_heading(turned[None], voxel_B)[0])) < 0.03
    # Only the band counts: legs spread front to back below it (rows 0-8: more than 0.25 m
    # below the centre at 8 cm voxels) leave the torso's axis as it was.
    torso, legs = _slab(0.4), _slab(np.pi / 2, rows=(0, 8), long=12.0, short=2.0)
    theta = float(pvh.principal_heading(jnp.asarray(torso + legs)[None], voxel_B)[0])
    assert abs(theta - 0.4) < 0.03
    whole = float(pvh.principal_heading(jnp.asarray(torso + legs)[None], voxel_B,
                                        band_m=(-2.0, 2.0))[0])
    assert abs(whole - 0.4) > 0.3  # with every height, the legs win
    empty = pvh.principal_heading(jnp.asarray(legs)[None], voxel_B)
    assert float(empty[0]) == 0.0
    with pytest.raises(ValueError, match="band_m: expected"):
        pvh.principal_heading(jnp.asarray(torso)[None], voxel_B, band_m=(0.4, -0.25))
    with pytest.raises(ValueError, match=r"voxel_m_B: expected shape \(1,\)"):
        pvh.principal_heading(jnp.asarray(torso)[None], jnp.full((2,), 0.08))


def test_a_canonical_heading_shows_the_net_a_turned_volume_and_turns_its_joints_back():
    config = demo.get_config("runlocal")
    config.pvh.canonical_heading = True
    task = stages.pvh_task(config.pvh, 2)
    seen = []
    fixed_joints = jnp.asarray([[[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]]])  # (1, J=2, 3), the net's

    def net(volume_BxDxHxWx1, rngs=None):
        seen.append(volume_BxDxHxWx1[..., 0])
        return jnp.repeat(fixed_joints, volume_BxDxHxWx1.shape[0], axis=0)

    angle = 0.7
    batch = {"volume": jnp.asarray(_slab(angle) * 255, jnp.uint8)[None],
             "voxel_m": jnp.full((1,), 0.08)}
    joints = np.asarray(task.predict(net, batch, None))
    # The net saw the slab turned onto x ...
    assert abs(float(pvh.principal_heading(seen[0], batch["voxel_m"])[0])) < 0.03
    # ... and its joints come back turned the other way, into the volume's frame: its x axis
    # onto the slab's long axis, heights unchanged.
    np.testing.assert_allclose(joints[0, 0], [np.cos(angle), 0.0, np.sin(angle)], atol=0.03)
    np.testing.assert_allclose(joints[0, 1], [0.0, 0.5, 0.0], atol=1e-6)
    # Off (the paper's), the net sees the volume as it is and its joints are returned as they are.
    config.pvh.canonical_heading = False
    seen.clear()
    plain = np.asarray(stages.pvh_task(config.pvh, 2).predict(net, batch, None))
    np.testing.assert_allclose(seen[0], batch["volume"] / 255.0, atol=1e-6)
    np.testing.assert_allclose(plain, fixed_joints)


def test_volume_records_carry_their_voxel_size():
    example = FakeCapture(num_frames=2)[0]
    record = tcinput.VolumeRecord().map(example)
    size = np.shape(example["volume"])[0]
    assert record["voxel_m"] == pytest.approx(float(example["volume_extent"]) / size)
    assert record["voxel_m"].dtype == np.float32
    # The world's floor is y = 0: relative to the centre it is at minus the centre's height.
    assert record["floor_y_m"] == pytest.approx(-float(np.asarray(example["volume_centre"])[1]))


def test_rotation_checks_shapes():
    with pytest.raises(ValueError, match="theta_B"):
        pvh.rotate_about_vertical(jnp.zeros((2, 4, 4, 4)), jnp.zeros((2, 3, 3)),
                                      jnp.zeros((3,)))
