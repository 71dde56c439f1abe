"""A folder's role in the report is the config's ``report:`` section: validated like every section,
outside the fingerprint, recorded in config.yaml and manifest.json, and read from there by the
report (no side-car written, no guess from the config's name)."""

import json
import pathlib
import shutil

import pytest
import yaml
from helpers import assert_refused
from tiny_results import tiny_results

from clx._errors import FolderError
from clx.experiments import load_config
from clx.report._inputs import SIDE_CAR, USER, load_folder

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = {
    "name": "t", "n_samples": 8, "t1": 2.0, "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb", "gains": {"kp": 20.0}},
}


@pytest.mark.parametrize("section, path, fragments", [
    ({"report": {"experiment": "rates", "lable": "x"}}, "report.lable",
     ["unknown key", "allowed: claim, experiment, in_hypotheses, label, variable"]),
    ({"report": {"experiment": "theorems"}}, "report.experiment", ["'rates'", "'robustness'", "theorems"]),
    ({"report": {"label": "x"}}, "report.experiment", ["required"]),
    ({"report": {"experiment": "rates", "claim": "thm4"}}, "report.claim", ["'thm1'", "'thm3'"]),
    ({"report": {"experiment": "stack", "variable": "gain"}}, "report.variable", ["'placement'", "'noise_rms'"]),
    ({"report": {"experiment": "rates", "in_hypotheses": "maybe"}}, "report.in_hypotheses", ["bool"]),
    ({"claim": {"kind": "exponential"}}, "claim", ["needs rate"]),
    ({"claim": {"kind": "ultimately_bounded", "bound": -1.0}}, "claim.bound", ["greater than 0"]),
    ({"claim": {"kind": "asymptotic", "rate": 1.0}}, "claim", ["rate belongs to a claim of kind exponential"]),
    ({"claim": {"kind": "linear"}}, "claim.kind", ["'exponential'", "'parameter_convergence'"]),
    ({"claim": {"kind": "asymptotic", "rat": 1.0}}, "claim.rat", ["unknown key", "allowed: bound, kind, rate"]),
])
def test_a_wrong_report_or_claim_section_is_refused_with_its_path(section, path, fragments):
    assert_refused({**BASE, **section}, path, fragments)


def test_report_and_claim_together_are_refused():
    assert_refused({**BASE, "report": {"experiment": "rates"}, "claim": {"kind": "asymptotic"}}, "",
                   ["both report: and claim: given"])


def test_the_sections_are_recorded_but_change_no_result():
    plain = load_config(BASE)
    placed = load_config({**BASE, "report": {"experiment": "stack", "variable": "k_theta", "label": "sweep"}})
    claimed = load_config({**BASE, "claim": {"kind": "exponential", "rate": 0.5, "statement": "fast"}})
    assert plain.fingerprint() == placed.fingerprint() == claimed.fingerprint()
    assert "report" not in plain.to_dict() and "claim" not in plain.to_dict()  # old folders' config.yaml unchanged
    assert placed.to_dict()["report"] == {"experiment": "stack", "variable": "k_theta", "label": "sweep"}
    assert claimed.to_dict()["claim"] == {"kind": "exponential", "rate": 0.5, "statement": "fast"}
    # the recorded config reads back to the same sections (a resume validates it)
    again = load_config(yaml.safe_load(placed.to_yaml()))
    assert again.report == placed.report and again.fingerprint() == placed.fingerprint()


def test_run_all_writes_no_side_car_and_guesses_nothing():
    text = (ROOT / "experiments" / "run_all.py").read_text()
    assert "clx_experiment.json" not in text and "SIDE_CAR" not in text
    inputs = (ROOT / "clx" / "report" / "_inputs.py").read_text()
    assert "startswith(\"exp-" not in inputs and "infer_meta" not in inputs


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


def test_the_run_records_the_section_and_the_report_reads_it(tiny):
    manifest = json.loads((tiny / "thm1" / "manifest.json").read_text())
    config = yaml.safe_load((tiny / "thm1" / "config.yaml").read_text())
    want = {"experiment": "rates", "claim": "thm1", "label": "tiny thm1"}  # configs/thm1_fsfb.yaml's, label overridden
    assert manifest["report"] == config["report"] == want and manifest["claim"] is None
    assert not (tiny / "thm1" / SIDE_CAR).exists()
    f = load_folder(tiny / "thm1")
    assert (f.experiment, f.claim, f.label) == ("rates", "thm1", "tiny thm1")
    kt = load_folder(tiny / "kt")
    assert (kt.experiment, kt.meta["variable"], kt.label) == ("stack", "k_theta", "tiny kt")


def _strip_role(src: pathlib.Path, dst: pathlib.Path) -> pathlib.Path:
    """A copy of ``src`` as a folder written without a report: section (an older or a user's folder)."""
    shutil.copytree(src, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest.pop("report"), manifest.pop("claim")
    (dst / "manifest.json").write_text(json.dumps(manifest))
    config = yaml.safe_load((dst / "config.yaml").read_text())
    config.pop("report")
    (dst / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    return dst


def test_a_folder_without_the_section_is_a_users_folder_whatever_its_name(tiny, tmp_path):
    f = load_folder(_strip_role(tiny / "thm1", tmp_path / "exp-robust-looks-like-one"))
    assert f.config["name"] == "thm1-fsfb"  # the name once guessed a rates folder from 'thm'
    assert f.experiment == USER and f.label == "thm1-fsfb"


def test_an_older_folders_side_car_is_still_read(tiny, tmp_path):
    old = _strip_role(tiny / "thm1", tmp_path / "old")
    (old / SIDE_CAR).write_text(json.dumps({"experiment": "baseline", "label": "old side-car", "scale": "small"}))
    f = load_folder(old)
    assert (f.experiment, f.label) == ("baseline", "old side-car")
    # the recorded section wins over a side-car
    (tmp_path / "both").mkdir()
    both = tiny / "thm1"
    shutil.copytree(both, tmp_path / "both" / "thm1")
    (tmp_path / "both" / "thm1" / SIDE_CAR).write_text(json.dumps({"experiment": "baseline", "label": "ignored"}))
    assert load_folder(tmp_path / "both" / "thm1").label == "tiny thm1"


def test_a_recorded_role_that_clx_did_not_write_is_refused(tiny, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(tiny / "thm1", bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["report"] = {"experiment": "everything"}
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FolderError, match="names no experiment"):
        load_folder(bad)


def test_a_section_added_to_a_finished_folder_is_recorded_by_a_resume_that_computes_nothing(tiny, tmp_path):
    from clx.experiments import resume

    folder = tmp_path / "thm1"
    shutil.copytree(tiny / "thm1", folder)
    config = yaml.safe_load((folder / "config.yaml").read_text())
    config["report"] = {"experiment": "baseline", "label": "relabelled"}
    (folder / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    chunks = {p.name: p.read_bytes() for p in (folder / "chunks").iterdir()}
    resume(folder, progress=False)
    assert json.loads((folder / "manifest.json").read_text())["report"] == config["report"]
    assert {p.name: p.read_bytes() for p in (folder / "chunks").iterdir()} == chunks  # nothing recomputed
    assert (load_folder(folder).experiment, load_folder(folder).label) == ("baseline", "relabelled")
