"""The history CLIs' shared arguments (training/history_cli.py): flags, defaults and --help."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from cdmsense.training import history, history_ablation, history_eval, history_tcn
from cdmsense.training.history_cli import add_campaigns, build_parser


def test_build_parser_defaults() -> None:
    parser, _ = build_parser("d", "train it", epochs=7, epochs_help="[7]")
    args = parser.parse_args(["build", "--data", "c.zip"])
    assert (args.command, args.data, args.out, args.seed, args.epochs) == \
        ("build", Path("c.zip"), Path("models"), 0, 7)
    with pytest.raises(SystemExit):
        parser.parse_args(["build"])  # --data is required


def test_campaigns_train_data_optional_or_required() -> None:
    parser, _ = build_parser("d", "b", epochs=1)
    add_campaigns(parser, train_help="t", fresh_help="f", train_required=False)
    args = parser.parse_args(["--fresh", "f.zip", "build", "--data", "c.zip"])
    assert (args.train_data, args.fresh) == (None, Path("f.zip"))


@pytest.mark.parametrize(("main", "argv", "flags"), [
    (history.main, ["build", "--help"], ["--data", "--out", "--seed", "--epochs", "--quiet",
                                        "no progress bar", "folder [models]"]),
    (history_tcn.main, ["build", "--help"], ["--data", "--epochs EPOCHS  [24]", "--name",
                                            "no progress lines"]),
    (history_eval.main, ["--help"], ["--model", "--train-data", "--fresh FRESH", "--retime"]),
    (history_ablation.main, ["--help"], ["--train-data TRAIN_DATA --fresh FRESH", "--seeds",
                                         "--epochs", "--quiet", "[0,1,2]"]),
])
def test_each_cli_help_names_its_flags(main: Callable[[list[str]], int], argv: list[str],
                                       flags: list[str], capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for flag in flags:
        assert flag in out
