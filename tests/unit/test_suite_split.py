"""scripts/check_test_split.py: `make pytest`'s two stages must run every test exactly once."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]
ALL = ["t.py::a", "t.py::b", "t.py::c"]


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_test_split",
                                                  ROOT / "scripts" / "check_test_split.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SPLIT = _script()


def write(directory: Path, name: str, selected: list[str], collected: list[str] = ALL) -> None:
    (directory / f"{name}.json").write_text(json.dumps({"collected": collected,
                                                        "selected": selected}))


def test_a_complete_disjoint_split_passes(tmp_path: Path) -> None:
    write(tmp_path, "parallel-gw0", ["t.py::a", "t.py::b"])
    write(tmp_path, "parallel-gw1", ["t.py::a", "t.py::b"])
    write(tmp_path, "serial-main", ["t.py::c"])
    assert SPLIT.main([str(tmp_path)]) == 0


def test_a_test_in_no_stage_fails(tmp_path: Path) -> None:
    write(tmp_path, "parallel-gw0", ["t.py::a"])
    write(tmp_path, "serial-main", ["t.py::c"])
    ok, message = SPLIT.check(SPLIT.load(tmp_path))
    assert not ok and "1 test(s) in no stage, e.g. t.py::b" in message


def test_a_test_in_both_stages_fails(tmp_path: Path) -> None:
    write(tmp_path, "parallel-gw0", ["t.py::a", "t.py::b"])
    write(tmp_path, "serial-main", ["t.py::b", "t.py::c"])
    ok, message = SPLIT.check(SPLIT.load(tmp_path))
    assert not ok and "in more than one stage, e.g. t.py::b" in message


def test_stages_that_collected_different_suites_fail(tmp_path: Path) -> None:
    write(tmp_path, "parallel-gw0", ["t.py::a", "t.py::b"])
    write(tmp_path, "serial-main", ["t.py::c", "t.py::d"], collected=[*ALL, "t.py::d"])
    ok, message = SPLIT.check(SPLIT.load(tmp_path))
    assert not ok and "collected a different suite" in message


def test_nothing_written_fails(tmp_path: Path) -> None:
    assert SPLIT.main([str(tmp_path)]) == 1
