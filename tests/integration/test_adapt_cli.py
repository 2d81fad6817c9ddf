"""``cdmsense adapt`` as a user runs it: one short twin trial on a replaced sensor unit in, a model
the estimator loads out (into the data directory's models/, never the shipped folder); every
wrong input a clear error. And ``evaluate --before`` on the unit's other trials: the adapted
model recovers at least half of the unadapted model's error (the issue's target)."""

from __future__ import annotations

import csv
import hashlib
import io
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from cdmsense.cli import main
from cdmsense.estimator import Estimator, OnnxModel
from cdmsense.sim.params import TwinParams
from cdmsense.training.dataset import load_dataset
from cdmsense.training.twin_data import TwinCampaign, generate_campaign

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"
SOURCE = MODELS / "fast.onnx"


def _unit_campaign(out: Path, sections: tuple[int, ...], *, seed: int = 11,
                   flat: float = 1.25) -> Path:
    """A campaign on the realistic twin with both sensors' flat resistance ``flat`` x the rig's
    (the shipped models' rig), the loop in 40-step increments to stay quick."""
    return generate_campaign(out, params=TwinParams.realistic(seed, rfs_unit_scale=(flat, 1.0)),
                             campaign=TwinCampaign(sections=sections, repeats=1, increment=40))


@pytest.fixture(scope="module")
def one_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _unit_campaign(tmp_path_factory.mktemp("unit") / "one.zip", (5,))


def _adapt(*args: str, data_dir: Path) -> tuple[int, str]:
    result = CliRunner().invoke(main, ["adapt", "--data-dir", str(data_dir), *args])
    return result.exit_code, result.output


def test_adapt_writes_a_model_the_estimator_loads(one_trial: Path, tmp_path: Path) -> None:
    code, out = _adapt("--model", "fast", "--data", str(one_trial), data_dir=tmp_path)
    assert code == 0, out
    path = tmp_path / "models" / "fast-adapted.onnx"
    assert f"wrote {path}" in out and "fit: mean joint error on the calibration trial" in out
    est = Estimator([tmp_path / "models", MODELS])
    rows = {r["name"]: r for r in est.models()}
    assert rows["fast-adapted"]["ok"], rows["fast-adapted"]["error"]
    assert rows["fast-adapted"]["origin"] == "user" and rows["fast"]["origin"] == "shipped"
    est.activate("fast-adapted")
    assert est.active_name == "fast-adapted"
    sc = OnnxModel(path).sidecar.raw
    adaptation = sc["adaptation"]
    assert adaptation["source_model"]["onnx_sha256"] == hashlib.sha256(
        SOURCE.read_bytes()).hexdigest()
    (trial,) = load_dataset(one_trial).trials
    assert adaptation["calibration_trial"]["digest"] == trial.digest
    assert adaptation["calibration_trial"]["rows"] == trial.rows
    # A unit 25 % above the rig's reads ρ 1.25 times higher: the map takes it back by ~1/1.25.
    for scale in adaptation["map"]["scale"]:
        assert scale == pytest.approx(0.8, abs=0.08)
    cal = adaptation["calibration_mean_error_mm"]
    assert cal["after"] < 0.2 * cal["before"]
    assert sc["metrics"] == {}  # the source's test figures were the old unit's
    # Again without --replace: refused, the model kept.
    code, out = _adapt("--model", "fast", "--data", str(one_trial), data_dir=tmp_path)
    assert code != 0 and "--replace" in out
    assert OnnxModel(path).sidecar.raw["adaptation"]["calibration_trial"]["digest"] == \
        trial.digest
    code, out = _adapt("--model", "fast", "--data", str(one_trial), "--replace",
                       "--space", "adc", data_dir=tmp_path)
    assert code == 0, out
    assert OnnxModel(path).sidecar.raw["adaptation"]["map"]["space"] == "adc"


def _csv_of(archive: Path, tmp_path: Path, *, blank_joints: bool = False,
            drop: str | None = None, flat: str | None = None) -> Path:
    import zipfile

    with zipfile.ZipFile(archive) as zf:
        name = next(n for n in zf.namelist() if n.startswith("full/"))
        rows = list(csv.reader(io.StringIO(zf.read(name).decode())))
    header = rows[0]
    joint_cols = [i for i, h in enumerate(header) if h[:1] in "xy" and h[1:].isdigit()]
    if blank_joints:
        for row in rows[1:]:
            for i in joint_cols:
                row[i] = ""
    if flat is not None:  # a sensor that never bent
        k = header.index(flat)
        for row in rows[1:]:
            row[k] = "520.0"
    if drop is not None:
        k = header.index(drop)
        rows = [r[:k] + r[k + 1:] for r in rows]
    out = tmp_path / ("bad.csv" if blank_joints or drop or flat else "trial.csv")
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    out.write_text(buf.getvalue())
    return out


def test_a_single_trial_csv_works_too(one_trial: Path, tmp_path: Path) -> None:
    trial = _csv_of(one_trial, tmp_path)
    code, out = _adapt("--model", str(SOURCE), "--data", str(trial), "--name", "unit7",
                       "--out", str(tmp_path / "mine"), data_dir=tmp_path)
    assert code == 0, out
    assert OnnxModel(tmp_path / "mine" / "unit7.onnx").name == "unit7"


def test_wrong_inputs_are_clear_errors(one_trial: Path, tmp_path: Path,
                                       tmp_path_factory: pytest.TempPathFactory) -> None:
    cases = {
        "no ground truth": (["--model", "fast", "--data",
                             str(_csv_of(one_trial, tmp_path, blank_joints=True))],
                            "recorded with the camera"),
        "wrong layout": (["--model", "fast", "--data",
                          str(_csv_of(one_trial, tmp_path_factory.mktemp("d"), drop="R_L"))],
                         "missing column(s) R_L"),
        "a sensor never bent": (["--model", "fast", "--data",
                                 str(_csv_of(one_trial, tmp_path_factory.mktemp("f"),
                                             flat="R_R"))],
                                "R_R move(s) less than 15 ADC counts"),
        "model not found": (["--model", "nosuch", "--data", str(one_trial)],
                            "no model of that name"),
        "shipped folder": (["--model", "fast", "--data", str(one_trial), "--out", str(MODELS)],
                           "shipped models' folder"),
        "shipped name": (["--model", "fast", "--data", str(one_trial), "--name", "paper"],
                         "a shipped model has that name"),
        "bad name": (["--model", "fast", "--data", str(one_trial), "--name", "../x"],
                     "model name"),
        "unknown trial": (["--model", "fast", "--data", str(one_trial), "--trial", "zz"],
                          "--trial zz: not in"),
    }
    for what, (args, message) in cases.items():
        code, out = _adapt(*args, data_dir=tmp_path / "dd")
        assert code != 0, what
        assert message in out, (what, out)
        assert "Traceback" not in out, what
    assert not (tmp_path / "dd" / "models").exists() or not any(
        (tmp_path / "dd" / "models").glob("*.onnx"))
    before = sorted(p.name for p in MODELS.iterdir())
    assert before == sorted(p.name for p in MODELS.iterdir())


def test_help_says_the_units_and_the_extra() -> None:
    out = " ".join(CliRunner().invoke(main, ["adapt", "--help"]).output.split())  # unwrapped
    for words in ("ground truth", "(mm)", "R_L, R_R", "'train' extra", "torch is not used",
                  "--before", "DATA_DIR/models"):
        assert words in out, words


@pytest.mark.slow
def test_adapting_recovers_at_least_half_the_error_on_the_units_other_trials(
        tmp_path: Path) -> None:
    archive = _unit_campaign(tmp_path / "unit.zip", (1, 2, 3, 4, 5), seed=12)
    data = load_dataset(archive)
    calibration = data.trials[4].name  # section 5
    code, out = _adapt("--model", "fast", "--data", str(archive), "--trial", calibration,
                       data_dir=tmp_path / "dd")
    assert code == 0, out
    result = CliRunner().invoke(main, [
        "evaluate", "--model", str(tmp_path / "dd" / "models" / "fast-adapted.onnx"),
        "--before", str(SOURCE), "--csv", f"unit={archive}", "--out", str(tmp_path / "ev")])
    assert result.exit_code == 0, result.output
    assert "Before and after the adaptation" in result.output
    report = json.loads((tmp_path / "ev" / "report.json").read_text())
    (row,) = report["before_after"]
    assert row["trials"] == 4 and calibration not in [t["trial"] for t in row["per_trial"]]
    before, after = row["before"]["total_mean_mm"], row["after"]["total_mean_mm"]
    assert before > 2.0  # the unadapted model is far off on the new unit
    assert row["recovered_fraction"] == pytest.approx(1 - after / before)
    assert row["recovered_fraction"] >= 0.5 and row["meets_target"]
    lo, hi = row["recovered_ci95"]
    assert lo <= row["recovered_fraction"] <= hi


def test_sim_dataset_puts_a_replaced_unit_on_the_rig(tmp_path: Path) -> None:
    tiny = ["--direct", "--sections", "2", "--repeats", "1", "--max-steps", "40",
            "--increment", "20", "--samples-per-step", "2", "--frames-per-step", "1"]
    runs = {}
    for label, extra in (("own", []), ("new", ["--rfs-unit", "1.25,0.8", "--rfs-unit-sensor",
                                               "L"])):
        result = CliRunner().invoke(main, ["sim-dataset", "--out", str(tmp_path / label),
                                           *tiny, *extra])
        assert result.exit_code == 0, result.output
        runs[label] = json.loads((tmp_path / label / "manifest.json").read_text())["twin"]
    own, new = runs["own"]["units"]["rfs"], runs["new"]["units"]["rfs"]
    assert new["L"]["flat_ohm"] == pytest.approx(1.25 * own["L"]["flat_ohm"], abs=0.2)
    assert new["L"]["gain_per_rad"] == pytest.approx(0.8 * own["L"]["gain_per_rad"], abs=1e-4)
    assert new["R"] == own["R"]
    assert runs["new"]["params"]["rfs_unit_scale"] == [1.25, 0.8]
    for bad, message in (("abc", "not 1 comma-separated numbers"),
                         ("1,2,3", "not 2 comma-separated numbers"),
                         ("0.01", "rfs_unit_scale")):
        result = CliRunner().invoke(main, ["sim-dataset", "--out", str(tmp_path / "bad"),
                                           *tiny, "--rfs-unit", bad])
        assert result.exit_code == 2 and message in result.output, (bad, result.output)


def test_evaluate_refuses_the_calibration_trial_and_unlike_models(one_trial: Path,
                                                                   tmp_path: Path) -> None:
    code, out = _adapt("--model", "fast", "--data", str(one_trial), data_dir=tmp_path)
    assert code == 0, out
    adapted = tmp_path / "models" / "fast-adapted.onnx"
    other = _unit_campaign(tmp_path / "other.zip", (5,), seed=13)
    runs = {
        "its own calibration trial": ([str(one_trial)], str(SOURCE), "nothing held out"),
        "a model of other outputs": ([str(other)], str(MODELS / "full.onnx"),
                                     "compare like with like"),
    }
    for what, (sets, before, message) in runs.items():
        result = CliRunner().invoke(main, ["evaluate", "--model", str(adapted), "--before",
                                           before, "--csv", *sets, "--out",
                                           str(tmp_path / "ev")])
        assert result.exit_code == 1, (what, result.output)
        assert message in result.output, (what, result.output)


def test_the_committed_new_unit_report_is_of_the_shipped_models() -> None:
    """docs/training.md "A new sensor unit" is generated from this report: when the shipped
    models are rebuilt, `python scripts/new_unit.py` must be run again."""
    report = json.loads((ROOT / "docs/data/new_unit/report.json").read_text())
    for name, entry in report["models"].items():
        sidecar = json.loads((MODELS / f"{name}.json").read_text())
        assert entry["onnx_sha256"] == sidecar["onnx_sha256"], (
            f"{name} was rebuilt: rerun scripts/new_unit.py, then scripts/docs_tables.py")
    for case in report["cases"]:
        if case["flat_factor"] != 1.0 or case["bend_factor"] != 1.0:
            assert all(m["meets_target"] for m in case["models"].values()), case["unit"]


@pytest.mark.slow
def test_the_running_daemon_lists_and_activates_the_adapted_model(one_trial: Path,
                                                                 tmp_path: Path) -> None:
    from support.daemon import running_daemon, wait_until

    code, out = _adapt("--model", "fast", "--data", str(one_trial), data_dir=tmp_path)
    assert code == 0, out
    with running_daemon(tmp_path, "--rig", "sim", "--camera", "none") as daemon, \
            daemon.client() as client:
        listing = client.get("/api/models").json()
        rows = {r["name"]: r for r in listing["models"]}
        assert rows["fast-adapted"]["ok"] and rows["fast-adapted"]["origin"] == "user"
        r = client.post("/api/models/fast-adapted/activate", headers=daemon.auth)
        assert r.status_code == 200, r.text
        assert wait_until(lambda: client.get("/api/models").json()["active"]
                          == "fast-adapted", 10.0)


def test_an_adapted_full_model_keeps_its_fixed_radii_not_the_partner_rule(
        one_trial: Path, tmp_path: Path) -> None:
    # The shipped full model's radii follow its distance to the depth model, which still reads
    # the old unit: the adapted model carries only the fixed radii (training.adapt).
    assert "partner" in json.loads((MODELS / "full.json").read_text())["intervals"]
    code, out = _adapt("--model", "full", "--data", str(one_trial), data_dir=tmp_path)
    assert code == 0, out
    intervals = OnnxModel(tmp_path / "models" / "full-adapted.onnx").sidecar.raw["intervals"]
    assert "partner" not in intervals
    assert intervals["radius_mm"] == json.loads(
        (MODELS / "full.json").read_text())["intervals"]["radius_mm"]
