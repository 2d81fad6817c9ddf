"""Check that ``make pytest``'s stages together ran every test exactly once.

Each stage's processes wrote ``DIR/STAGE-WORKER.json`` (tests/support/split_record.py): the node
ids collected before ``-m`` and the ones selected. Every process must have collected the same
tests; the stages' selections must not overlap and together must be all of them.

    python scripts/check_test_split.py .pytest-split
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path


def check(records: dict[str, list[dict[str, list[str]]]]) -> tuple[bool, str]:
    """``records``: per stage, what each of its processes wrote. Returns (ok, what was found)."""
    if not records:
        return False, "no stage wrote its test list (was CDMSENSE_TEST_SPLIT set?)"
    problems: list[str] = []
    everything: set[str] | None = None
    chosen: dict[str, set[str]] = {}
    for stage, processes in sorted(records.items()):
        for record in processes:
            collected = set(record["collected"])
            if everything is None:
                everything = collected
            elif collected != everything:
                problems.append(f"stage {stage} collected a different suite: "
                                f"{len(collected ^ everything)} test(s) differ")
        selections = {frozenset(record["selected"]) for record in processes}
        if len(selections) > 1:
            problems.append(f"the processes of stage {stage} selected different tests")
        chosen[stage] = set().union(*selections)
    assert everything is not None
    ran = Counter(test for tests in chosen.values() for test in tests)
    twice = sorted(test for test, times in ran.items() if times > 1)
    missing = sorted(everything - set(ran))
    if twice:
        problems.append(f"{len(twice)} test(s) in more than one stage, e.g. {twice[0]}")
    if missing:
        problems.append(f"{len(missing)} test(s) in no stage, e.g. {missing[0]}")
    parts = " + ".join(f"{len(tests)} {stage}" for stage, tests in sorted(chosen.items()))
    summary = f"test split: {len(everything)} tests collected, {parts}"
    if problems:
        return False, summary + "; " + "; ".join(problems)
    return True, summary + ": each ran exactly once"


def load(directory: Path) -> dict[str, list[dict[str, list[str]]]]:
    records: dict[str, list[dict[str, list[str]]]] = {}
    for path in sorted(directory.glob("*-*.json")):
        stage = path.stem.rsplit("-", 1)[0]
        records.setdefault(stage, []).append(json.loads(path.read_text()))
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", type=Path, help="where the stages wrote their test lists")
    args = parser.parse_args(argv)
    ok, message = check(load(args.directory))
    print(message)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
