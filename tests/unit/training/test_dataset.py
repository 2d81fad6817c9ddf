"""Datasets: archives and plain CSV folders, the section of a trial, errors, the split."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from cdmsense.training.dataset import (
    PAPER_COLUMNS,
    DatasetError,
    load_dataset,
    section_from_name,
    split_by_trial,
    targets_of,
)


def _paper_folder(archive: Path, out: Path, rename: bool = False) -> Path:
    """The archive's paper-layout CSVs alone, as a lab would have them."""
    out.mkdir()
    with zipfile.ZipFile(archive) as zf:
        for i, name in enumerate(n for n in zf.namelist() if n.startswith("paper/")):
            target = out / (f"run{i:02d}.csv" if rename else Path(name).name)
            target.write_bytes(zf.read(name))
    return out


def test_archive_loads_with_sections_from_the_manifest(small_archive: Path) -> None:
    ds = load_dataset(small_archive)
    assert ds.kind == "archive" and ds.source == "twin_data" and ds.manifest_sha256
    assert len(ds.trials) == 15
    assert sorted({t.section for t in ds.trials}) == [1, 2, 3, 4, 5]
    assert all(t.section_source == "manifest" for t in ds.trials)
    t = ds.trials[0]
    assert t.inputs.shape == (73 * 2, 4) and t.joints_mm.shape == (146, 5, 2)
    assert t.signed_steps is not None and t.signed_steps.min() == -1440


def test_paper_csv_folder_section_from_name_and_from_depth(small_archive: Path,
                                                            tmp_path: Path) -> None:
    named = load_dataset(_paper_folder(small_archive, tmp_path / "named"))
    anonymous = load_dataset(_paper_folder(small_archive, tmp_path / "anon", rename=True))
    assert {t.section_source for t in named.trials} == {"file name"}
    assert {t.section_source for t in anonymous.trials} == {"depth"}
    by_rows = {t.inputs.tobytes(): t.section for t in named.trials}
    assert all(by_rows[t.inputs.tobytes()] == t.section for t in anonymous.trials)
    # The paper layout carries no index: rows are numbered in file order.
    assert list(named.trials[0].index[:3]) == [0, 1, 2]


def test_targets_paper_and_full(small_archive: Path) -> None:
    ds = load_dataset(small_archive)
    t = next(t for t in ds.trials if t.section == 4)
    assert np.array_equal(targets_of([t], "paper"), t.joints_mm[:, 3, :])
    assert targets_of([t], "full").shape == (t.rows, 10)


@pytest.mark.parametrize("name,section", [("01_s3_r1_trial3", 3), ("section5-left", 5),
                                          ("sec_2", 2), ("trial12", None), ("s9_x", None)])
def test_section_from_name(name: str, section: int | None) -> None:
    assert section_from_name(name) == section


def _write(path: Path, header: str, *rows: str) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def test_bad_files_name_the_file_and_the_column(tmp_path: Path) -> None:
    header = ",".join(PAPER_COLUMNS)
    good = "17.7,17.7,512,512," + ",".join(["1.0"] * 10)
    missing = _write(tmp_path / "missing_s1.csv", header.replace(",x3", ",xx3"), good)
    with pytest.raises(DatasetError, match=r"missing_s1\.csv: missing column\(s\) x3"):
        load_dataset(missing)
    bad = _write(tmp_path / "bad_s1.csv", header, good, "17.7,17.7,abc,512," +
                 ",".join(["1.0"] * 10))
    with pytest.raises(DatasetError, match=r"bad_s1\.csv: line 3, column R_L: 'abc'"):
        load_dataset(bad)
    far = _write(tmp_path / "far.csv", header, "5,5,512,512," + ",".join(["1.0"] * 10))
    with pytest.raises(DatasetError, match=r"far\.csv: cannot tell the section"):
        load_dataset(far)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no CSV files"):
        load_dataset(tmp_path / "empty")
    zipfile.ZipFile(tmp_path / "x.zip", "w").close()
    with pytest.raises(DatasetError, match=r"x\.zip: archive without manifest\.json"):
        load_dataset(tmp_path / "x.zip")


def test_rows_without_ground_truth_are_skipped(tmp_path: Path) -> None:
    header = ",".join(PAPER_COLUMNS)
    f = _write(tmp_path / "t_s2.csv", header, "37.3,37.3,512,512," + ",".join(["1"] * 10),
               "37.3,37.3,513,512" + "," * 10)
    t = load_dataset(f).trials[0]
    assert t.rows == 1 and t.skipped_rows == 1 and t.section == 2


def test_split_is_by_trial_stratified_and_seeded(small_archive: Path) -> None:
    ds = load_dataset(small_archive)
    a = split_by_trial(ds.trials, 7)
    assert a == split_by_trial(ds.trials, 7)
    assert a != split_by_trial(ds.trials, 8)
    parts = [set(a.train), set(a.validation), set(a.test)]
    assert sum(map(len, parts)) == 15 and not (parts[0] & parts[1] or parts[0] & parts[2]
                                              or parts[1] & parts[2])
    assert sorted(ds.trial(n).section for n in a.test) == [1, 2, 3, 4, 5]
    # Section 1's first trial (virgin sensors) is extra training data: 2 train, 1 test there.
    assert sorted(ds.trial(n).section for n in a.train) == [1, 1, 2, 3, 4, 5]
    assert sorted(ds.trial(n).section for n in a.validation) == [2, 3, 4, 5]
    assert a.as_dict()["by"] == "trial"


def test_the_campaigns_first_trial_always_trains(small_archive: Path) -> None:
    ds = load_dataset(small_archive)
    first = ds.trials[0].name
    for seed in range(6):
        split = split_by_trial(ds.trials, seed)
        assert first in split.train and split.pinned_to_train == (first,)
    free = split_by_trial(ds.trials, 0, first_to_train=False)
    assert free.pinned_to_train == ()
