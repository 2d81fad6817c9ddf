"""The store: SQLite (WAL) for trials, rows, campaigns and calibrations; CSV exports."""

from cdmsense.store.db import DB_FILENAME, Store, read_campaign_trials, read_rows, read_trial
from cdmsense.store.errors import DuplicateRow, StoreError, StoreFull, StoreWriteError
from cdmsense.store.export import (
    FULL_COLUMNS,
    LAYOUTS,
    PAPER_COLUMNS,
    Layout,
    iter_csv,
    to_csv,
)
from cdmsense.store.records import (
    FLAG_CAMERA_PREFIX,
    FLAG_ESTOP_SEEN,
    FLAG_FEW_SAMPLES,
    FLAG_NO_CAMERA,
    CampaignRecord,
    TrialDraft,
    TrialRecord,
    TrialRow,
)
from cdmsense.store.schema import MIGRATIONS, SCHEMA_VERSION, migrate

__all__ = [
    "DB_FILENAME",
    "FLAG_CAMERA_PREFIX",
    "FLAG_ESTOP_SEEN",
    "FLAG_FEW_SAMPLES",
    "FLAG_NO_CAMERA",
    "FULL_COLUMNS",
    "LAYOUTS",
    "MIGRATIONS",
    "PAPER_COLUMNS",
    "SCHEMA_VERSION",
    "CampaignRecord",
    "DuplicateRow",
    "Layout",
    "Store",
    "StoreError",
    "StoreFull",
    "StoreWriteError",
    "TrialDraft",
    "TrialRecord",
    "TrialRow",
    "iter_csv",
    "migrate",
    "read_campaign_trials",
    "read_rows",
    "read_trial",
    "to_csv",
]
