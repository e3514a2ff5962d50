"""experiments/*.py, command-line overrides through config_flags, and the sweep runner."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import pytest
from absl import flags
from flax import nnx
from ml_collections import config_flags

from experiments import demo, parse_arg
from tcjax import sweep
from tcjax.models import cpm
from tcjax.training import stages, trainer

REPO = Path(__file__).resolve().parents[1]
DEMO = str(REPO / "experiments" / "demo.py")
PAPER = str(REPO / "experiments" / "paper.py")
BENCHMARK = str(REPO / "experiments" / "benchmark.py")


def parse(*argv: str):
    """The locked config that ``tcjax.main``'s flags would give for ``argv``."""
    values = flags.FlagValues()
    argv = ["prog", *argv]
    holder = config_flags.DEFINE_config_file("config", None, flag_values=values, lock_config=True,
                                             sys_argv=argv)
    values(argv)
    return holder.value


def test_parse_arg_casts_to_the_defaults_types():
    args = parse_arg("runlocal,frames=60,lr=0.5", runlocal=False, frames=10, lr=1.0, name="x")
    assert (args.runlocal, args.frames, args.lr, args.name) == (True, 60, 0.5, "x")
    assert parse_arg(None, runlocal=False).runlocal is False
    assert parse_arg("runlocal=false", runlocal=True).runlocal is False
    with pytest.raises(ValueError, match="unknown setting 'subjects'"):
        parse_arg("subjects=2", runlocal=False)
    with pytest.raises(ValueError, match="frames needs a value"):
        parse_arg("frames", frames=1)


def kernel_shapes(task) -> dict[str, tuple[int, ...]]:
    """``{path: shape}`` of the kernels of a task's model, built abstractly (shapes only:
    building it for real would compile every initialiser)."""
    model = nnx.eval_shape(lambda: task.make_model(nnx.Rngs(0)))
    return {"/".join(map(str, path[:-1])): param.get_value().shape
            for path, param in nnx.iter_graph(model)
            if isinstance(param, nnx.Param) and path[-1] == "kernel"}


def test_the_paper_config_builds_the_papers_networks():
    """§3.2 at J = 26: Table 1's ConvNet, two LSTM layers of 1024 cells over 5 frames, the
    64-unit fusion layer, with the paper's dropout, augmentation and RMSprop rates."""
    config = parse(f"--config={PAPER}")
    j3 = 3 * 26
    convnet = stages.pvh_task(config.pvh, 26)
    assert list(kernel_shapes(convnet).values()) == [
        (5, 5, 5, 1, 64), (3, 3, 3, 64, 96), (3, 3, 3, 96, 96), (3, 3, 3, 96, 96),
        (3 * 3 * 3 * 96, 1024), (1024, 1024), (1024, j3)]
    model = nnx.eval_shape(lambda: convnet.make_model(nnx.Rngs(0)))
    assert [d.rate for d in model.dropouts] == [0.5, 0.5] and convnet.augment is not None
    lstm = stages.lstm_task(config.lstm, 26)
    assert kernel_shapes(lstm) == {
        "layers/0/cell/dense_i": (j3, 4 * 1024), "layers/0/cell/dense_h": (1024, 4 * 1024),
        "layers/1/cell/dense_i": (1024, 4 * 1024), "layers/1/cell/dense_h": (1024, 4 * 1024),
        "readout": (1024, j3)}
    assert [stage.look_back(config) for stage in stages.STAGES] == [1, 5, 5, 1, 1, 5, 1]
    fusion = stages.fusion_task(config.fusion, 26)
    assert kernel_shapes(fusion) == {"hidden": (2 * j3, 64), "readout": (64, j3)}
    rates = [stage.task(config, 26).key.optimizer.learning_rate for stage in stages.STAGES]
    assert rates == [1e-4, 1e-3, 1e-3, 1e-4, 1e-4, 1e-3, 1e-4]
    # RMSprop where the paper names it (the LSTMs, the fusion layer); the ConvNets' are ours.
    names = [stage.task(config, 26).key.optimizer.name for stage in stages.STAGES]
    assert names == ["adam", "rmsprop", "rmsprop", "rmsprop", "adam", "rmsprop", "rmsprop"]
    # Tri-CPM's CPM at Wei et al.'s size (experiments import ml_collections only, so the base
    # config holds a copy of tcjax.models.cpm.PAPER_SIZE).
    assert config.cpm.model.to_dict() == cpm.PAPER_SIZE
    assert (config.cpm.sigma_px, config.cpm.dataset) == (cpm.PAPER_SIGMA_PX,
                                                         "total_capture/crops_paper")
    assert "tricpm" in config.stages
    assert parse(f"--config={PAPER}:convnet_lr=3e-5").pvh.train.learning_rate == 3e-5


def _leaves(config: ml_collections.ConfigDict, prefix: str = "") -> dict[str, object]:
    """``{"pvh.model.conv_features": (8, 16, 16, 16), ...}``: every value by its dotted key."""
    out = {}
    for key, value in config.items():
        if isinstance(value, ml_collections.ConfigDict):
            out |= _leaves(value, f"{prefix}{key}.")
        else:
            out[prefix + key] = value
    return out


@pytest.mark.parametrize("experiment", [DEMO, PAPER, BENCHMARK])
def test_runlocal_changes_only_sizes_steps_and_workers(experiment):
    full, tiny = parse(f"--config={experiment}"), parse(f"--config={experiment}:runlocal")
    changed = {k for k, v in _leaves(tiny).items() if _leaves(full)[k] != v}
    sizes = {"pvh.model.conv_features", "pvh.model.fc_features", "pvh.model.conv_impl",
             "lstm.model.hidden_size", "fusion.model.hidden_size", "data.worker_count",
             *(f"cpm.model.{key}" for key in tiny.cpm.model)}
    loop = {f"{stage}.train.{key}" for stage in ("pvh", "lstm", "fusion", "cpm")
            for key in ("batch_size", "eval_batch_size", "num_steps", "eval_every_steps",
                        "log_every_steps")}
    assert changed <= sizes | loop
    assert {"pvh.train.num_steps", "lstm.model.hidden_size"} <= changed
    assert all(tiny[stage].train.num_steps == 2 for stage in ("pvh", "lstm", "fusion"))


def test_the_papers_runlocal_steps_every_stage_on_the_pipelines_batches():
    """Each run's training step traced (not compiled: a real run of the ConvNet's step costs
    tens of seconds here) on the batch shapes the pipeline feeds it: the volumes of the
    config's size, or look-back windows of the streams the run reads."""
    config = parse(f"--config={PAPER}:runlocal")
    mesh = trainer.make_mesh()
    for stage in stages.STAGES:
        run = trainer.Trainer(stage.task(config, 21), mesh)
        b = config[stage.section].train.batch_size
        if stage.source == "crops":  # tcjax.data.input.CropViewSource's records
            batch = {"crop": jax.ShapeDtypeStruct((b, 32, 32, 3), jnp.uint8),
                     "uv": jax.ShapeDtypeStruct((b, 21, 2), jnp.float32),
                     "visible": jax.ShapeDtypeStruct((b, 21), jnp.float32)}
            state, step_metrics = jax.eval_shape(run.train_step, run.state_shape, batch,
                                                 jax.random.key(0))
            assert set(step_metrics) == {"loss", "learning_rate"}
            continue
        if stage.reads:
            window = (b, stage.look_back(config), len(stage.reads), 21, 3)
            batch = {"inputs": jax.ShapeDtypeStruct(window, jnp.float32)}
        else:
            volume = (b, *(config.pvh.model.volume_size,) * 3)
            batch = {"volume": jax.ShapeDtypeStruct(volume, jnp.uint8),
                     "voxel_m": jax.ShapeDtypeStruct((b,), jnp.float32),  # VolumeRecord's
                     "floor_y_m": jax.ShapeDtypeStruct((b,), jnp.float32)}
        batch["targets"] = jax.ShapeDtypeStruct((b, 21, 3), jnp.float32)
        state, step_metrics = jax.eval_shape(run.train_step, run.state_shape, batch,
                                             jax.random.key(0))
        assert jax.tree.structure(state) == jax.tree.structure(run.state_shape), stage.name
        assert {k: v.shape for k, v in step_metrics.items()} == {
            "loss": (), "mpjpe_mm": (), "learning_rate": ()}, stage.name


def test_a_command_line_override_reaches_the_model():
    config = parse(f"--config={DEMO}:runlocal", "--config.pvh.model.conv_features=(3, 5, 5, 7)",
                   "--config.lstm.model.hidden_size=6", "--config.fusion.model.hidden_size=5")
    convs = [shape for path, shape in kernel_shapes(stages.pvh_task(config.pvh, 21)).items()
             if path.startswith("convs")]
    assert [shape[-1] for shape in convs] == [3, 5, 5, 7]
    # Each layer's four gates: a (inputs, 4·6) and a (6, 4·6) kernel; the read-out (6, 3·J).
    assert kernel_shapes(stages.lstm_task(config.lstm, 21)) == {
        "layers/0/cell/dense_i": (63, 24), "layers/0/cell/dense_h": (6, 24),
        "layers/1/cell/dense_i": (6, 24), "layers/1/cell/dense_h": (6, 24), "readout": (6, 63)}
    assert kernel_shapes(stages.fusion_task(config.fusion, 21)) == {
        "hidden": (126, 5), "readout": (5, 63)}


def test_stages_and_splits_take_a_repeated_flag_or_a_tuple_literal():
    config = parse(f"--config={DEMO}", "--config.stages=pvh", "--config.stages=lstm",
                   "--config.data.eval_splits=('test_seen', 'test_unseen')")
    assert config.stages == ("pvh", "lstm")
    assert config.data.eval_splits == ("test_seen", "test_unseen")
    assert parse(f"--config={DEMO}", "--config.stages=fusion").stages == ("fusion",)


def test_the_config_is_locked_against_unknown_keys():
    with pytest.raises((AttributeError, flags.Error), match="no_such_width"):
        parse(f"--config={DEMO}", "--config.pvh.model.no_such_width=3")


@pytest.mark.heavy  # 8-15 s on 2 cores: tcjax.main starts in a process of its own
def test_main_refuses_an_unknown_override(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "tcjax.main", f"--config={DEMO}:runlocal",
         f"--workdir={tmp_path}", "--config.pvh.train.no_such_rate=1"],
        capture_output=True, text=True, cwd=REPO, check=False)
    assert out.returncode != 0
    assert "no_such_rate" in out.stderr


def test_sweep_expands_to_distinct_valid_points():
    points = sweep.expand(DEMO)
    assert points == demo.sweep() and len(points) == 4
    names = [sweep.point_name(p) for p in points]
    assert len(set(names)) == 4
    assert names[0] == "pvh.model.conv_features=8-16-16-16,pvh.train.learning_rate=0.001"


def test_sweep_rejects_a_key_the_config_lacks(tmp_path):
    experiment = tmp_path / "bad.py"
    experiment.write_text(
        "from experiments import demo\n"
        "get_config = demo.get_config\n"
        "def sweep():\n    return [{'pvh.train.learnig_rate': 1e-3}]\n")
    with pytest.raises(KeyError, match="learnig_rate"):
        sweep.expand(str(experiment))


def test_a_job_command_parses_back_to_its_point(tmp_path):
    point = {"pvh.model.conv_features": (8, 16, 16, 16), "pvh.train.learning_rate": 3e-4,
             "stages": ("pvh", "lstm")}
    command = sweep.job_command(f"{DEMO}:runlocal", tmp_path, point)
    assert command[1:3] == ["-m", "tcjax.main"]
    config = parse(*[a for a in command[3:] if a.startswith("--config")])
    assert config.pvh.model.conv_features == (8, 16, 16, 16)
    assert config.pvh.train.learning_rate == 3e-4
    assert config.stages == ("pvh", "lstm")


def test_run_sweep_gives_each_point_a_workdir_and_sorts_the_table(tmp_path, monkeypatch):
    mpjpe = {1e-3: 80.0, 3e-4: 60.0}

    def fake_job(command, log_path):
        workdir = Path(next(a for a in command if a.startswith("--workdir="))[10:])
        lr = float(next(a for a in command if a.startswith("--config.pvh.train.learning_rate="))
                   .split("=")[1])
        if lr == 1e-3 and "(16, 24, 24, 24)" in " ".join(command):
            return 1  # a failed job: no summary, listed last
        workdir.mkdir(parents=True, exist_ok=True)
        summary = {"stages": {"pvh": {"val_mpjpe_mm": mpjpe[lr] + 5}},
                   "val_mpjpe_mm": mpjpe[lr] + ("(16," in " ".join(command))}
        (workdir / "summary.json").write_text(json.dumps(summary))
        return 0

    monkeypatch.setattr(sweep, "run_job", fake_job)
    md = sweep.run_sweep(DEMO, tmp_path, jobs=2)
    rows = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert [float(r["val_mpjpe_mm"]) for r in rows[:3]] == [60.0, 61.0, 80.0]
    assert rows[3]["val_mpjpe_mm"] == "" and rows[3]["status"] == "1"
    assert {r["point"] for r in rows} == {sweep.point_name(p) for p in demo.sweep()}
    assert md.read_text().count("\n") == 6  # header, rule, four points


def test_a_point_whose_summary_was_cut_short_has_no_result(tmp_path):
    """A killed job can leave half a summary.json; the sweep's table lists the point without a
    result instead of crashing, and sorts it after the points that have one."""
    good, cut = {"lr": 1e-3}, {"lr": 3e-4}
    for point, text in ((good, '{"val_mpjpe_mm": 50.0, "stages": {"pvh": {"val_mpjpe_mm": 50.0}}}'),
                        (cut, '{"val_mpjpe_mm": 4')):
        (tmp_path / sweep.point_name(point)).mkdir()
        (tmp_path / sweep.point_name(point) / "summary.json").write_text(text)
    rows = sweep.summarize(tmp_path, [cut, good], {})
    assert [r["point"] for r in rows] == [sweep.point_name(good), sweep.point_name(cut)]
    assert rows[0]["val_mpjpe_mm"] == 50.0 and rows[0]["pvh_mm"] == 50.0
    assert rows[1]["val_mpjpe_mm"] is None


def test_the_demos_cpm_maps_its_crops_finely_and_its_rejection_scales_with_its_frames():
    from experiments import h36m

    for config in (demo.get_config(), h36m.get_config("demo")):
        model = nnx.eval_shape(lambda c=config: cpm.CPM(21, **c.cpm.model, rngs=nnx.Rngs(0)))
        assert model.stride == 4  # 16² belief maps of the 64-px crops, as DEMO_SIZE's
        assert config.cpm.sigma_px == cpm.DEMO_SIGMA_PX
        # E = ½ where a·x + b = 0: 6 px of the demo's 240-px frames, 40 px of 1920-px ones.
        assert -config.cpm.b / config.cpm.a == pytest.approx(6.0)
    paper = parse(f"--config={PAPER}")
    assert -paper.cpm.b / paper.cpm.a == pytest.approx(40.0)
    assert paper.cpm.dataset == "total_capture/crops_paper"
