"""The train and freeze_study command-line tools (run() called directly, main() for parsing)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from roadside_perception.cli import freeze_study
from roadside_perception.cli import train as train_cli
from roadside_perception.model.train import load_training_checkpoint, read_results_csv
from test_train_data import write_fake_dataset

TINY = ["--weights", "scratch", "--arch", "n", "--batch", "4", "--imgsz", "64", "--workers",
        "0", "--device", "cpu", "--no-augment"]


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_fake_dataset(tmp_path_factory.mktemp("cli") / "ds", n_train=6, n_val=2)


def _main(module, argv: list[str]) -> int:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as exc:
        module.main(argv)
    return int(exc.value.code)


def test_help_has_examples_and_kebab_flags() -> None:
    text = train_cli.build_parser().format_help()
    assert "examples:" in text and "ros2 run roadside_perception train" in text
    for flag in ("--max-train-images", "--yaw-encoding", "--loss-weights", "--val-every",
                 "--resume", "--patience", "--freeze"):
        assert flag in text
    assert "examples:" in freeze_study.build_parser().format_help()


def test_warmup_epochs_flag_reaches_the_config() -> None:
    args = vars(train_cli.build_parser().parse_args(["--data", "d", "--warmup-epochs", "0.5"]))
    cfg = train_cli.config_from_options(args.pop("data"), Path("o"), **args)
    assert cfg.warmup_epochs == 0.5
    assert train_cli.config_from_options(Path("d"), Path("o")).warmup_epochs == 3.0


def test_nominal_batch_flag_sets_the_images_per_step() -> None:
    args = vars(train_cli.build_parser().parse_args(["--data", "d", "--batch", "8",
                                                     "--nominal-batch", "8"]))
    cfg = train_cli.config_from_options(args.pop("data"), Path("o"), **args)
    assert (cfg.batch, cfg.nominal_batch) == (8, 8)
    assert train_cli.config_from_options(Path("d"), Path("o")).nominal_batch == 64


def test_train_then_resume(toy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                           ) -> None:
    out = tmp_path / "run"
    code = _main(train_cli, ["--data", str(toy), "--out", str(out), "--epochs", "1",
                             "--loss-weights", "5", "1", "2", "--yaw-encoding", "wrapped", *TINY])
    assert code == 0
    assert "trained 1 epochs" in capsys.readouterr().out
    for name in ("results.csv", "results.png", "last.pt", "best.pt", "summary.json"):
        assert (out / name).is_file(), name
    cfg = load_training_checkpoint(out / "last.pt")["train_config"]
    assert cfg["loss_weights"] == [5.0, 1.0, 2.0] and cfg["yaw_encoding"] == "wrapped"
    assert cfg["epochs"] == 1 and cfg["augment"]["hsv_v"] == 0.0
    # extend the finished run by one epoch through --resume
    assert _main(train_cli, ["--resume", "--out", str(out), "--epochs", "2"]) == 0
    rows = read_results_csv(out / "results.csv")
    assert [r["epoch"] for r in rows] == [1.0, 2.0]
    assert json.loads((out / "summary.json").read_text())["epochs"] == 2


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--data", "{tmp}/missing"], "no manifest.json"),
        (["--data", "{toy}", "--weights", "nope.pt"], "weights 'nope.pt' not found"),
        (["--data", "{toy}", "--imgsz", "65"], "imgsz = 65"),
        (["--data", "{toy}", "--freeze", "30", "--weights", "scratch"], "freeze = 30"),
        (["--resume", "{tmp}/none.pt"], "cannot load checkpoint"),
    ],
)
def test_errors_are_one_line_exit_1(toy: Path, tmp_path: Path, argv: list[str], match: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(tmp=tmp_path, toy=toy) for a in argv]
    code = _main(train_cli, [*argv, "--out", str(tmp_path / "o"), "--epochs", "1",
                             "--device", "cpu", "--workers", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith("train: error:") and match in err[0]


def test_freeze_study_table_and_curves(toy: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "study"
    argv = ["--data", str(toy), "--out", str(out), "--epochs", "2", "--freeze", "0", "2", *TINY]
    assert _main(freeze_study, argv) == 0
    assert "| No Freeze |" in capsys.readouterr().out
    with (out / "table2.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["label"] for r in table] == ["No Freeze", "1-2"]
    assert all(float(r["val_box"]) > 0 and float(r["train_obj"]) > 0 for r in table)
    with (out / "curves.csv").open() as f:
        curves = list(csv.DictReader(f))
    assert [(c["freeze"], c["epoch"]) for c in curves] == [
        ("0", "1"), ("0", "2"), ("2", "1"), ("2", "2")]
    assert table[1]["train_box"] == curves[3]["train_box"]  # end value = last epoch
    for name in ("table2.md", "fig9_box_loss.png", "fig10_obj_loss.png"):
        assert (out / name).stat().st_size > 100
    assert load_training_checkpoint(out / "freeze_02" / "last.pt")["train_config"]["freeze"] == 2
    # a second call reuses the finished runs instead of retraining
    mtime = (out / "freeze_00" / "last.pt").stat().st_mtime_ns
    assert _main(freeze_study, argv) == 0
    assert (out / "freeze_00" / "last.pt").stat().st_mtime_ns == mtime
    # ... but refuses a run directory made with another recipe
    other = [a if a != "2" else "3" for a in argv[:6]] + argv[6:]
    assert _main(freeze_study, other) == 1
    assert "another configuration" in capsys.readouterr().err
