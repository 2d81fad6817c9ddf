"""The command-line arguments the history modules share, in one place: the ``build`` subcommand
of :mod:`~cdmsense.training.history` and :mod:`~cdmsense.training.history_tcn` (``--data``,
``--out``, ``--seed``, ``--epochs``), the two campaigns :mod:`~cdmsense.training.history_eval`
and :mod:`~cdmsense.training.history_ablation` score on (``--train-data``, ``--fresh``), the
``--quiet`` switch, and the exit with the install hint when PyTorch is missing.

Each CLI keeps its own help strings where they say something of its own (what its campaign is
for, what its progress looks like); the flags, types and defaults come from here.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

MIXED_CAMPAIGN_HELP = "a campaign archive recorded with --pattern mixed"


def build_parser(description: str, build_help: str, *, epochs: int,
                 epochs_help: str | None = None
                 ) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    """A parser with one ``build`` subcommand taking ``--data`` (required), ``--out`` (folder,
    ``models``), ``--seed`` (0) and ``--epochs`` (``epochs``); the parser and the subcommand's
    parser, for the caller's own arguments after these."""
    parser = argparse.ArgumentParser(description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help=build_help)
    build.add_argument("--data", type=Path, required=True, help=MIXED_CAMPAIGN_HELP)
    build.add_argument("--out", type=Path, default=Path("models"), help="folder [models]")
    build.add_argument("--seed", type=int, default=0, help="split and training seed [0]")
    build.add_argument("--epochs", type=int, default=epochs, help=epochs_help)
    return parser, build


def add_campaigns(parser: argparse.ArgumentParser, *, train_help: str, fresh_help: str,
                  train_required: bool = True) -> None:
    """``--train-data``, the mixed campaign the history model trains on, and ``--fresh``
    (required), a fresh campaign none of it trained on (archives)."""
    parser.add_argument("--train-data", type=Path, required=train_required, help=train_help)
    parser.add_argument("--fresh", type=Path, required=True, help=fresh_help)


def add_quiet(parser: argparse.ArgumentParser, help: str = "no progress lines") -> None:
    """``--quiet``: no progress on stderr (the caller passes ``progress=not args.quiet``)."""
    parser.add_argument("--quiet", action="store_true", help=help)


def torch_missing() -> bool:
    """True, with the install hint on stderr, when PyTorch is not installed (the CLI then
    returns 2); False when it is."""
    try:
        import torch  # noqa: F401
    except ImportError:
        from cdmsense.training.train import TRAIN_EXTRA_HINT

        print(TRAIN_EXTRA_HINT, file=sys.stderr)
        return True
    return False
