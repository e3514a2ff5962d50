"""experiments/*.py, command-line overrides through config_flags, and the sweep runner."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from absl import flags
from flax import nnx
from ml_collections import config_flags

from experiments import demo, paper, parse_arg
from tcjax import sweep, train

REPO = Path(__file__).resolve().parents[1]
DEMO = str(REPO / "experiments" / "demo.py")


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


def test_paper_config_holds_the_papers_numbers():
    config = paper.get_config()
    assert config.pvh.model.conv_features == (64, 96, 96, 96)
    assert config.pvh.model.fc_features == (1024, 1024)
    assert config.pvh.model.dropout_rate == 0.5 and config.pvh.rotate
    assert (config.lstm.look_back, config.lstm.model.hidden_size, config.lstm.model.num_layers) \
        == (5, 1024, 2)
    assert config.lstm.train.learning_rate == 1e-3
    assert (config.fusion.model.hidden_size, config.fusion.train.learning_rate) == (64, 1e-4)
    assert paper.get_config("convnet_lr=3e-5").pvh.train.learning_rate == 3e-5


def test_runlocal_is_tiny_and_every_batch_fits_its_split():
    config = demo.get_config("runlocal")
    for stage in ("pvh", "lstm", "fusion"):
        assert config[stage].train.num_steps <= 2
        assert config[stage].train.batch_size <= 4


def test_a_command_line_override_reaches_the_model():
    config = parse(f"--config={DEMO}:runlocal", "--config.pvh.model.conv_features=(3, 5, 5, 7)",
                   "--config.lstm.model.hidden_size=6")
    # Abstract models (shapes only): building them for real would compile every initialiser.
    convnet = nnx.eval_shape(lambda: train.pvh_task(config, 21).make_model(nnx.Rngs(0)))
    convs = [m for _, m in nnx.iter_graph(convnet) if isinstance(m, nnx.Conv)]
    assert [c.out_features for c in convs] == [3, 5, 5, 7]
    lstm = nnx.eval_shape(lambda: train.lstm_task(config, "imu", 21).make_model(nnx.Rngs(0)))
    sizes = {p.get_value().shape[-1] for _, p in nnx.iter_graph(lstm) if isinstance(p, nnx.Param)}
    assert 4 * 6 in sizes or 6 in sizes  # a gate matrix or the hidden state itself


def test_the_config_is_locked_against_unknown_keys():
    with pytest.raises((AttributeError, flags.Error), match="no_such_width"):
        parse(f"--config={DEMO}", "--config.pvh.model.no_such_width=3")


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
             "stages": "pvh,lstm"}
    command = sweep.job_command(f"{DEMO}:runlocal", tmp_path, point)
    assert command[1:3] == ["-m", "tcjax.main"]
    config = parse(*[a for a in command[3:] if a.startswith("--config")])
    assert config.pvh.model.conv_features == (8, 16, 16, 16)
    assert config.pvh.train.learning_rate == 3e-4
    assert config.stages == "pvh,lstm"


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
