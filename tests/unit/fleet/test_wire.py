"""The lab's names: subjects, keys and object names that NATS accepts and that parse back."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdmsense.fleet.wire import (
    COMMANDS,
    ArchiveInfo,
    WireError,
    archive_name,
    check_rig_id,
    command_subject,
    events_subject,
    split_subject,
)

rig_ids = st.from_regex(r"\A[A-Za-z0-9_-]{1,64}\Z")
topics = st.lists(st.from_regex(r"\A[a-z0-9_-]{1,12}\Z"), min_size=1, max_size=3).map(".".join)


# Generating from regexes is slow on a loaded machine (the health check failed there once
# with 1 example in 7.8 s); the property itself is cheap and unchanged.
@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
          deadline=None)
@given(rig_ids, topics)
def test_an_events_subject_splits_back_into_its_rig_and_topic(rig: str, topic: str) -> None:
    subject = events_subject(rig, topic)
    assert " " not in subject and "*" not in subject and ">" not in subject
    assert split_subject(subject) == (rig, "events", topic)


@given(st.text(max_size=70))
def test_a_rig_id_is_one_subject_token_or_refused(candidate: str) -> None:
    try:
        check_rig_id(candidate)
    except WireError:
        assert not candidate or len(candidate) > 64 or any(
            not (c.isascii() and (c.isalnum() or c in "-_")) for c in candidate)
    else:
        assert "." not in candidate and 1 <= len(candidate) <= 64


@pytest.mark.parametrize("bad", ["", "a.b", "a b", "a*", "a>", "é", "x" * 65, "rig/1"])
def test_bad_rig_ids_are_refused_with_the_reason(bad: str) -> None:
    with pytest.raises(WireError, match="subject token"):
        check_rig_id(bad)


def test_every_command_has_one_token_subject_under_cmd() -> None:
    for verb in COMMANDS:
        subject = command_subject("rig-a", verb)
        assert split_subject(subject) == ("rig-a", "cmd", verb)
        assert "." not in verb
    with pytest.raises(WireError, match="unknown command"):
        command_subject("rig-a", "selfdestruct")


def test_archive_names_are_stable_per_dataset_and_differ_across_data_directories() -> None:
    one = archive_name("rig-a", "campaign", 7, 1_714_000_000.0)
    assert one == archive_name("rig-a", "campaign", 7, 1_714_000_000.4)  # same dataset
    assert one.startswith("rig-a/campaign-000007-") and one.endswith(".zip")
    assert one != archive_name("rig-a", "campaign", 7, 1_715_000_000.0)  # a new data dir
    assert one != archive_name("rig-b", "campaign", 7, 1_714_000_000.0)
    assert one != archive_name("rig-a", "trial", 7, 1_714_000_000.0)


@given(rig_ids, st.sampled_from(["campaign", "trial"]), st.integers(1, 2**62),
       st.sampled_from(["completed", "aborted", "interrupted"]), st.integers(0, 10**6),
       st.text(max_size=250), st.from_regex(r"\A[0-9a-f]{64}\Z"))
def test_archive_headers_parse_back(rig: str, kind: str, dataset_id: int, state: str,
                                    rows: int, label: str, fingerprint: str) -> None:
    info = ArchiveInfo(rig, kind, dataset_id, state, rows, label, fingerprint,  # type: ignore[arg-type]
                       "boot1")
    headers = info.headers()
    assert all(isinstance(v, list) and all(isinstance(x, str) for x in v)
               for v in headers.values())
    assert all(x.isascii() for v in headers.values() for x in v)
    back = ArchiveInfo.from_headers(headers)
    assert back is not None
    assert (back.rig, back.kind, back.dataset_id, back.state, back.rows, back.fingerprint) == (
        rig, kind, dataset_id, state, rows, fingerprint)


def test_foreign_objects_are_not_taken_for_archives() -> None:
    assert ArchiveInfo.from_headers(None) is None
    assert ArchiveInfo.from_headers({"Cdm-Kind": ["photo"]}) is None
    assert ArchiveInfo.from_headers({"Cdm-Kind": ["trial"], "Cdm-Id": ["x"]}) is None
