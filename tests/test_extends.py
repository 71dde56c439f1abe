"""``extends:``: a config states only what differs from another; the resolved config (what a folder
records) is the merge, so a folder never reads the parent and a changed parent is a changed input."""

import copy
import pathlib

import pytest
import yaml

from clx._errors import FolderError
from clx.experiments import ConfigError, load_config, make_plan
from clx.experiments import _config_files
from clx.results._store import prepare_folder

ROOT = pathlib.Path(__file__).resolve().parents[1]
PARENT = {
    "name": "parent", "n_samples": 8, "t1": 2.0, "seed": 3, "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb", "gains": {"kp": 20.0, "kr": 20.0}},
    "stack": {"times": [0.25, 0.5, 0.75, 1.0]},
    "sampling": {"q0": {"uniform": [-0.5, 0.5]}, "theta": {"relative_uniform": 0.2}},
    "output": {"hist_range": [-14.0, 6.0], "n_save": 21},
}


def write(path: pathlib.Path, data) -> pathlib.Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def test_the_child_overrides_the_parent_key_by_key_and_replaces_lists(tmp_path):
    write(tmp_path / "base" / "parent.yaml", PARENT)
    child = {"extends": "base/parent.yaml", "name": "child", "controller": {"gains": {"kp": 30.0}},
             "stack": {"times": [0.3, 0.6]}, "output": {"hist_range": [-10.0, 2.0]}}
    got = load_config(write(tmp_path / "child.yaml", child)).to_dict()
    # the same config written out in full, by hand
    full = copy.deepcopy(PARENT)
    full["name"] = "child"
    full["controller"]["gains"]["kp"] = 30.0  # merged: kr stays
    full["stack"]["times"] = [0.3, 0.6]  # a list is replaced, not merged entry by entry
    full["output"]["hist_range"] = [-10.0, 2.0]
    assert got == load_config(full).to_dict()
    assert got["controller"]["gains"]["kr"] == 20.0 and "extends" not in got


def test_a_chain_resolves_each_path_against_its_own_file_and_overrides_apply_last(tmp_path):
    write(tmp_path / "a" / "grand.yaml", PARENT)
    write(tmp_path / "a" / "b" / "parent.yaml", {"extends": "../grand.yaml", "t1": 3.0, "seed": 5})
    child = write(tmp_path / "child.yaml", {"extends": "a/b/parent.yaml", "seed": 7})
    cfg = load_config(child, ["t1=4.0"])
    assert (cfg.t1, cfg.seed, cfg.name, cfg.n_samples) == (4.0, 7, "parent", 8)


def test_a_parents_module_path_is_relative_to_the_parent(tmp_path):
    parent = {"controller": {"name": "Law", "module": "law.py"}}
    write(tmp_path / "lib" / "parent.yaml", parent)
    raw = _config_files.resolve_extends({"extends": "lib/parent.yaml"}, tmp_path, str(tmp_path / "c.yaml"))
    assert raw["controller"]["module"] == str((tmp_path / "lib" / "law.py").resolve())


def test_a_cycle_is_refused_with_its_chain(tmp_path):
    write(tmp_path / "a.yaml", {"extends": "b.yaml", **PARENT})
    write(tmp_path / "b.yaml", {"extends": "a.yaml"})
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "a.yaml")
    msg = dict(info.value.problems)["extends"]
    assert "a cycle of extends" in msg
    assert msg.index("a.yaml") < msg.index("b.yaml") < msg.rindex("a.yaml")
    write(tmp_path / "self.yaml", {"extends": "self.yaml", **PARENT})
    with pytest.raises(ConfigError, match="a cycle of extends"):
        load_config(tmp_path / "self.yaml")


def test_bad_parents_are_refused_before_any_work(tmp_path, monkeypatch):
    cases = {"missing.yaml": "does not exist", "list.yaml": "holds a list, not a config"}
    write(tmp_path / "list.yaml", "- 1\n- 2\n")
    for target, fragment in cases.items():
        with pytest.raises(ConfigError, match=fragment):
            load_config(write(tmp_path / "c.yaml", {"extends": target}))
    with pytest.raises(ConfigError, match="must be the path of a config file"):
        load_config(write(tmp_path / "c.yaml", {"extends": ["a.yaml"]}))
    # the YAML reader's bounds hold for a parent too
    write(tmp_path / "big.yaml", PARENT)
    monkeypatch.setattr("clx._yaml.MAX_BYTES", 50)
    with pytest.raises(ConfigError, match="larger than 50 bytes"):
        load_config(write(tmp_path / "c.yaml", {"extends": "big.yaml"}), base_dir=tmp_path)
    monkeypatch.undo()
    # and a chain is bounded in length
    write(tmp_path / "chain" / "f0.yaml", PARENT)
    for i in range(1, _config_files.MAX_EXTENDS + 2):
        write(tmp_path / "chain" / f"f{i}.yaml", {"extends": f"f{i - 1}.yaml"})
    with pytest.raises(ConfigError, match=f"more than {_config_files.MAX_EXTENDS} files chained"):
        load_config(tmp_path / "chain" / f"f{_config_files.MAX_EXTENDS + 1}.yaml")
    load_config(tmp_path / "chain" / f"f{_config_files.MAX_EXTENDS - 1}.yaml")  # within the bound: fine


def test_the_folder_records_the_resolved_config_and_a_changed_parent_is_a_changed_input(tmp_path):
    write(tmp_path / "parent.yaml", PARENT)
    child = write(tmp_path / "child.yaml", {"extends": "parent.yaml", "name": "child"})
    out = tmp_path / "out"
    prepare_folder(make_plan(load_config(child), out))
    recorded = yaml.safe_load((out / "config.yaml").read_text())
    assert "extends" not in recorded and recorded["controller"]["gains"]["kp"] == 20.0
    (tmp_path / "parent.yaml").unlink()  # the folder needs no parent: its config reloads alone
    assert load_config(out / "config.yaml").fingerprint() == load_config({**PARENT, "name": "child"}).fingerprint()
    write(tmp_path / "parent.yaml", {**PARENT, "t1": 2.5})  # the parent changes under the folder
    with pytest.raises(FolderError) as info:
        prepare_folder(make_plan(load_config(child), out))
    assert "holds results of another experiment" in str(info.value) and "t1" in dict(info.value.problems)


LAW_CONFIGS = {"fsfb": "thm1_fsfb.yaml", "ofb_gradient": "thm2_ofb_gradient.yaml",
               "ofb_composite": "thm3_ofb_composite.yaml", "no_cl": "baseline_no_cl.yaml", "icl": "baseline_icl.yaml"}
LEVELS = {"noise": "noise_rms", "disturbance": "disturbance_max", "coulomb": "coulomb", "drift": "drift"}


def test_the_robustness_configs_are_their_laws_batch_with_one_level_grid():
    """What each exp_robust_<input>_<law>.yaml says it is, checked against the law's own config."""
    files = sorted((ROOT / "configs").glob("exp_robust_*.yaml"))
    assert len(files) == 20
    same = ("seed", "t1", "system", "trajectory", "stack", "sampling", "solver")
    for path in files:
        inp, law = path.stem[len("exp_robust_"):].split("_", 1)
        cfg = load_config(path).to_dict()
        ref = load_config(ROOT / "configs" / LAW_CONFIGS[law]).to_dict()
        assert {k: cfg[k] for k in same} == {k: ref[k] for k in same}, path.name
        assert cfg["controller"] == ref["controller"], path.name
        grids = {k: v for k, v in cfg["perturbation"].items() if isinstance(v, dict)}
        assert list(grids) == [LEVELS[inp]] and grids[LEVELS[inp]]["grid"][0] == 0.0, path.name
        assert cfg["report"]["experiment"] == "robustness" and cfg["report"]["variable"] == LEVELS[inp], path.name
        assert cfg["name"] == path.stem.replace("_", "-") and cfg["n_samples"] == 256, path.name
        assert len(path.read_text().splitlines()) <= 8, path.name  # it states only what differs
