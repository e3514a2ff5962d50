"""tcjax.evaluation.tables and tcjax.evaluation.figures: Table 3 numbers on the right frames, the
files' shapes, and pictures that show what they claim (bars and lines of the errors, skeleton pixels
where the joints
project, joints on the right voxel)."""

import csv
import json
import math

import cv2
import numpy as np
import pytest

from tcjax.evaluation import figures, tables
from tcjax.evaluation.tables import STREAM_NAMES
from tcjax.geometry import metrics
from tcjax.geometry.cameras import look_at, make_camera, project, stack_cameras
from tcjax.geometry.skeleton import TOTALCAPTURE_21

# Designed error (mm) of every joint of every frame in each cell, per stream; unseen/A3 has no
# frames. Frame counts differ per cell, so a frame-weighted mean differs from a mean of cells.
CELLS = {  # (subject, sequence, frames): column
    (1, "walking2", 3): "seen/W2",
    (2, "freestyle3", 5): "seen/FS3",
    (3, "acting3", 2): "seen/A3",
    (4, "walking2", 4): "unseen/W2",
    (5, "freestyle3", 6): "unseen/FS3",
}
ERRORS_MM = {
    "pvh": {"seen/W2": 10.0, "seen/FS3": 20.0, "seen/A3": 30.0, "unseen/W2": 40.0,
            "unseen/FS3": 50.0},
    "fused": {"seen/W2": 5.0, "seen/FS3": 7.0, "seen/A3": 9.0, "unseen/W2": 11.0,
              "unseen/FS3": 13.0},
}  # fmt: skip


def _errors_of_length(rng, shape, lengths_mm):
    """Random directions of the given lengths (mm) as metre offsets, shape (..., 3)."""
    d = rng.normal(size=shape)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d * (np.asarray(lengths_mm)[..., None] / 1000.0)


def _capture(rng, joints=5):
    subjects, sequences, columns = [], [], []
    for (subject, sequence, frames), column in CELLS.items():
        subjects += [subject] * frames
        sequences += [sequence] * frames
        columns += [column] * frames
    order = rng.permutation(len(subjects))  # frames of a cell need not be contiguous
    subjects = np.array(subjects)[order]
    sequences = [sequences[i] for i in order]
    columns = np.array(columns)[order]
    truth = rng.normal(scale=0.5, size=(len(subjects), joints, 3))
    preds = {}
    for stream, errors in ERRORS_MM.items():
        lengths = np.array([errors[c] for c in columns])[:, None].repeat(joints, axis=1)
        preds[stream] = truth + _errors_of_length(rng, truth.shape, lengths)
    return preds, truth, subjects, sequences, columns


def test_paper_table_scores_each_cell_on_its_frames():
    rng = np.random.default_rng(0)
    preds, truth, subjects, sequences, columns = _capture(rng)
    table = tables.paper_table(preds, truth, subjects, sequences)
    assert list(table) == ["pvh", "fused"]  # STREAMS order, not the dict's
    for stream, errors in ERRORS_MM.items():
        assert list(table[stream]) == list(tables.COLUMNS)
        for column, mm in errors.items():
            mask = columns == column
            assert table[stream][column] == pytest.approx(
                metrics.mpjpe(preds[stream][mask], truth[mask])
            )
            assert table[stream][column] == pytest.approx(mm)
        assert math.isnan(table[stream]["unseen/A3"])
        frames = {c: n for (_, _, n), c in CELLS.items()}
        weighted = sum(frames[c] * e for c, e in errors.items()) / sum(frames.values())
        assert table[stream]["mean"] == pytest.approx(weighted)
        assert table[stream]["mean"] == pytest.approx(metrics.mpjpe(preds[stream], truth))
    cell_mean = np.mean(list(ERRORS_MM["pvh"].values()))
    assert table["pvh"]["mean"] != pytest.approx(cell_mean)  # the data tells the two apart


def test_paper_table_follows_seen_subjects_and_joint_indices():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(4, 6, 3))
    lengths = np.array([[10.0] * 3 + [90.0] * 3] * 4)  # joints 0-2 err 10 mm, 3-5 err 90 mm
    pred = truth + _errors_of_length(rng, truth.shape, lengths)
    subjects, sequences = np.array([3, 3, 1, 1]), ["acting3"] * 4
    table = tables.paper_table({"imu": pred}, truth, subjects, sequences, seen_subjects=(1, 2))
    assert table["imu"]["seen/A3"] == pytest.approx(metrics.mpjpe(pred[2:], truth[2:]))
    assert table["imu"]["unseen/A3"] == pytest.approx(metrics.mpjpe(pred[:2], truth[:2]))
    only = tables.paper_table({"imu": pred}, truth, subjects, sequences, joint_indices=(0, 1, 2))
    assert only["imu"]["seen/A3"] == pytest.approx(10.0)
    assert only["imu"]["mean"] == pytest.approx(10.0)
    assert tables.paper_table({"imu": pred}, truth, subjects, sequences)["imu"]["mean"] == (
        pytest.approx(50.0)
    )


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(sequences=["walking1", "walking2"]), "sequences_T.*walking1"),
        (dict(subjects=np.array([1.0, 4.0])), "subjects_T"),
        (dict(subjects=np.array([1, 4, 5])), "sequences_T: expected shape"),
        (dict(predictions={"pvh": np.zeros((2, 3, 3)), "ours": np.zeros((2, 3, 3))}), "ours"),
        (dict(predictions={"pvh": np.zeros((2, 4, 3))}), r"predictions\['pvh'\].*\(2, 3, 3\)"),
    ],
)
def test_paper_table_rejects_bad_input_naming_it(change, match):
    args = (
        dict(
            predictions={"pvh": np.zeros((2, 3, 3))},
            subjects=np.array([1, 4]),
            sequences=["walking2", "acting3"],
        )
        | change
    )
    with pytest.raises(ValueError, match=match):
        tables.paper_table(args["predictions"], np.zeros((2, 3, 3)), args["subjects"],
                           args["sequences"])  # fmt: skip


def _table():
    rng = np.random.default_rng(2)
    preds, truth, subjects, sequences, _ = _capture(rng)
    preds |= {s: preds["pvh"] + 0.001 * (i + 1) for i, s in enumerate(("imu", "imu_tsp"))}
    return tables.paper_table(preds, truth, subjects, sequences)


def test_write_tables_json_shape_and_nan_as_null(tmp_path):
    table = _table()
    paths = tables.write_tables(table, tmp_path / "results" / "demo")
    assert sorted(paths) == ["metrics.json", "table.csv", "table.md"]
    text = paths["metrics.json"].read_text()
    assert "NaN" not in text
    loaded = json.loads(text)
    assert list(loaded) == ["pvh", "imu", "imu_tsp", "fused"]
    for stream, row in loaded.items():
        assert list(row) == list(tables.COLUMNS)
        assert row["unseen/A3"] is None
        for column in tables.COLUMNS[:-1]:
            if column != "unseen/A3":
                assert row[column] == pytest.approx(table[stream][column])
    assert paths["table.md"].read_text() == tables.format_table(table)
    with open(paths["table.csv"], newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["stream", *tables.COLUMNS]
    assert [r[0] for r in rows[1:]] == list(loaded)
    assert float(rows[1][1]) == table["pvh"]["seen/W2"]  # full precision
    assert rows[1][tables.COLUMNS.index("unseen/A3") + 1] == ""
    leftovers = [p.name for p in paths["table.md"].parent.iterdir() if p.name.startswith(".")]
    assert leftovers == []  # no temporary files stay behind


def test_format_table_has_a_row_per_stream_and_seven_columns():
    table = _table()
    lines = tables.format_table(table).strip().split("\n")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    assert cells[0][1:] == list(tables.COLUMNS)
    assert all(len(row) == 1 + len(tables.COLUMNS) for row in cells)
    body = cells[2:]
    assert [row[0] for row in body] == ["PVH", "IMU", "IMU-TSP", "Fused"]
    pvh = body[0]
    assert pvh[1] == f"{table['pvh']['seen/W2']:.1f}"
    assert pvh[tables.COLUMNS.index("unseen/A3") + 1] == "–"


def test_format_table_rejects_a_row_with_missing_columns():
    with pytest.raises(ValueError, match=r"table\['pvh'\]: expected columns"):
        tables.format_table({"pvh": {"mean": 1.0}})


def _read_png(path):
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None
    return image


def _errors_by_frame_and_joint(rng, truth):
    """Stream i errs 5(i+1) + j + 3f mm at joint j of frame f; streams given in reverse order."""
    frames, joints = truth.shape[:2]
    lengths = np.arange(joints)[None, :] + 3.0 * np.arange(frames)[:, None]
    return {s: truth + _errors_of_length(rng, truth.shape, lengths + 5.0 * (i + 1))
            for i, s in reversed(list(enumerate(tables.STREAMS)))}


def test_per_joint_bars_are_each_streams_error_at_each_joint(tmp_path):
    rng = np.random.default_rng(3)
    truth = rng.normal(size=(8, 21, 3))
    preds = _errors_by_frame_and_joint(rng, truth)
    fig, ax = figures.per_joint_errors_figure(preds, truth)
    assert [t.get_text() for t in ax.get_xticklabels()] == list(TOTALCAPTURE_21.names)
    assert [c.get_label() for c in ax.containers] == [STREAM_NAMES[s] for s in tables.STREAMS]
    for i, bars in enumerate(ax.containers):
        # Mean over the 8 frames of 5(i+1) + j + 3f: 5(i+1) + j + 10.5 mm.
        heights = [b.get_height() for b in bars]
        np.testing.assert_allclose(heights, 5.0 * (i + 1) + np.arange(21) + 10.5, rtol=1e-9)
        centres = [b.get_x() + b.get_width() / 2 for b in bars]
        np.testing.assert_allclose(np.round(centres), np.arange(21))  # bar j over joint j
    bars = _read_png(figures.plot_per_joint_errors(preds, truth, tmp_path / "per_joint.png"))
    assert bars.shape[0] >= 300 and bars.shape[1] >= 600
    with pytest.raises(ValueError, match="joint_names"):
        figures.plot_per_joint_errors(preds, truth, tmp_path / "x.png", joint_names=["a", "b"])


def test_error_over_time_lines_follow_the_frame_numbers(tmp_path):
    rng = np.random.default_rng(4)
    truth = rng.normal(size=(8, 21, 3))
    preds = _errors_by_frame_and_joint(rng, truth)
    frames = np.arange(8)[::-1]  # row r is frame 7 − r
    fig, ax = figures.error_over_time_figure(preds, truth, frames_T=frames, title="S4 walking2")
    lines = ax.get_lines()
    assert [line.get_label() for line in lines] == [STREAM_NAMES[s] for s in tables.STREAMS]
    for i, line in enumerate(lines):
        np.testing.assert_array_equal(line.get_xdata(), np.arange(8))
        # Row r: mean over joints of 5(i+1) + j + 3r = 5(i+1) + 10 + 3r mm, at frame k = 7 − r.
        expected = 5.0 * (i + 1) + 10.0 + 3.0 * (7 - np.arange(8))
        np.testing.assert_allclose(line.get_ydata(), expected, rtol=1e-9)
    path = figures.plot_error_over_time(preds, truth, tmp_path / "over_time.png", frames)
    over_time = _read_png(path)
    assert over_time.shape[0] >= 250 and over_time.shape[1] >= 600


def _rig(width=320, height=240):
    cams = []
    for position in ((0.0, 1.0, 4.0), (3.0, 1.5, 1.0)):
        R, t = look_at(position, (0.0, 1.0, 0.0))
        cams.append(make_camera(300.0, 300.0, 160.0, 120.0, R, t, width=width, height=height))
    return stack_cameras(cams)


CHAIN = (-1, 0, 1)  # a three-joint arm is enough to draw


def test_skeleton_overlay_draws_where_the_joints_project(tmp_path):
    cams = _rig()
    truth = np.array([[[0.0, 1.4, 0.0], [0.3, 1.0, 0.1], [0.4, 0.6, 0.0]]] * 2)
    truth[1] += np.array([-0.2, 0.0, 0.0])
    estimate = truth + np.array([-0.5, -0.1, 0.2])
    images = np.full((2, 2, 240, 320, 3), 40, np.uint8)
    path = figures.draw_skeletons_on_frames(
        images, cams, truth, estimate, tmp_path / "frames.png", parents=CHAIN, labels_F=["a", "b"]
    )
    grid = _read_png(path)
    assert grid.shape == (2 * 240, 2 * 320, 3)
    for f in range(2):
        for c in range(2):
            cam = figures.camera_at(cams, c)
            for joints, colour in ((truth, figures.TRUTH_BGR), (estimate, figures.ESTIMATE_BGR)):
                uv, _ = project(cam, joints[f])
                for u, v in np.round(np.asarray(uv)).astype(int):
                    assert 20 < u < 300 and 20 < v < 220  # inside the tile, clear of the label
                    pixel = grid[f * 240 + v, c * 320 + u]
                    np.testing.assert_array_equal(pixel, colour)
    assert (grid[230, 5] == 40).all() and (grid[470, 630] == 40).all()  # background untouched


def test_skeleton_overlay_follows_the_tile_scale(tmp_path):
    cams = _rig()
    truth = np.array([[[0.0, 1.4, 0.0], [0.3, 1.0, 0.1], [0.4, 0.6, 0.0]]])
    images = np.zeros((1, 2, 240, 320), np.uint8)  # grey frames are accepted
    path = figures.draw_skeletons_on_frames(
        images, cams, truth, truth + 1.0, tmp_path / "small.png", parents=CHAIN, tile_width=160
    )
    grid = _read_png(path)
    assert grid.shape == (120, 320, 3)
    uv, _ = project(figures.camera_at(cams, 1), truth[0])
    # Pixel centres at integers: a pixel u maps to (u + 0.5)·s − 0.5 at scale s.
    for u, v in np.round((np.asarray(uv) + 0.5) * 0.5 - 0.5).astype(int):
        np.testing.assert_array_equal(grid[v, 160 + u], figures.TRUTH_BGR)


def test_tiles_are_labelled_with_the_cameras_own_numbers(tmp_path):
    cams = _rig()
    truth = np.array([[[0.0, 1.4, 0.0], [0.3, 1.0, 0.1], [0.4, 0.6, 0.0]]])
    images = np.zeros((1, 2, 240, 320), np.uint8)

    def label_region(numbers, name):
        path = figures.draw_skeletons_on_frames(
            images, cams, truth, truth, tmp_path / name, parents=CHAIN, tile_width=160,
            camera_numbers=numbers,
        )  # fmt: skip
        return _read_png(path)[:24, :160]

    default = label_region(None, "default.png")
    np.testing.assert_array_equal(label_region([1, 2], "same.png"), default)
    assert not np.array_equal(label_region([3, 7], "other.png"), default)
    with pytest.raises(ValueError, match="camera_numbers: expected 2 numbers, got 1"):
        label_region([3], "bad.png")


def test_draw_skeleton_skips_joints_behind_the_camera():
    cam = figures.camera_at(_rig(), 0)  # at z = 4 looking toward −z
    image = np.zeros((240, 320, 3), np.uint8)
    behind = np.array([[0.0, 1.0, 6.0], [0.1, 1.0, 6.0], [0.2, 1.0, 6.0]])
    assert not figures.draw_skeleton(image, cam, behind, CHAIN, (255, 255, 255)).any()
    nan = np.full((3, 3), np.nan)
    assert not figures.draw_skeleton(image, cam, nan, CHAIN, (255, 255, 255)).any()
    with pytest.raises(ValueError, match="image_HxWx3"):
        figures.draw_skeleton(image[:10], cam, behind, CHAIN, (255, 255, 255))


def test_world_to_voxel_inverts_the_volume_convention():
    n, extent, centre = 10, 2.0, np.array([0.5, 1.0, -0.3])
    idx = np.array([[2, 5, 7], [0, 0, 0], [9, 9, 9]])
    world = centre + (idx - (n - 1) / 2) * (extent / n)  # docs/conventions.md, Volumes
    np.testing.assert_allclose(figures.world_to_voxel(world, centre, extent, n), idx, atol=1e-12)


def _rendered(fig):
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3]


def _pixel(fig, ax, xy):
    x, y = ax.transData.transform(xy)
    return int(round(fig.bbox.height - y)), int(round(x))  # display y grows upward


def test_volume_projection_puts_the_joint_on_its_voxel(tmp_path):
    n, extent, centre = 10, 2.0, np.array([0.5, 1.0, -0.3])
    volume = np.zeros((n, n, n), np.uint8)
    ijk = (2, 5, 7)
    volume[ijk] = 255
    joint = centre + (np.array(ijk) - (n - 1) / 2) * (extent / n)
    expected = {0: (2, 5), 1: (7, 5), 2: (2, 7)}  # front (x, y), side (z, y), top (x, z)

    fig, axes = figures.volume_projections_figure(volume, centre, extent)
    image = _rendered(fig)
    for p, ax in enumerate(axes):
        row, col = _pixel(fig, ax, expected[p])
        assert (image[row, col] > 200).all()  # the bright voxel, in white
        row, col = _pixel(fig, ax, (expected[p][0] + 2, expected[p][1]))
        assert (image[row, col] < 50).all()  # its empty neighbours, in black

    fig, axes = figures.volume_projections_figure(
        volume, centre, extent, truth_Jx3=joint[None], parents=(-1,)
    )
    image = _rendered(fig)
    green = tuple(int(figures.TRUTH_COLOUR[i : i + 2], 16) for i in (1, 3, 5))
    for p, ax in enumerate(axes):
        row, col = _pixel(fig, ax, expected[p])
        np.testing.assert_allclose(image[row, col], green, atol=8)

    path = figures.plot_volume_projections(
        volume, centre, extent, tmp_path / "pvh.png", truth_Jx3=joint[None],
        estimate_Jx3=joint[None] + 0.3, parents=(-1,),
    )  # fmt: skip
    png = _read_png(path)
    assert png.shape[0] >= 300 and png.shape[1] >= 800
    with pytest.raises(ValueError, match="volume_NxNxN"):
        figures.plot_volume_projections(volume[:, :5], centre, extent, tmp_path / "bad.png")
