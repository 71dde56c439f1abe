"""The verdict on R*(gain) can go both ways (issue 27), and the 2-D map refuses a constant axis."""

import numpy as np
import pytest

from clx.report._radius import radius_section, radius_verdict
from clx.report._verdicts import FAILS, HOLDS, INCONCLUSIVE


def _points(brackets, censored_last=False):
    pts = [dict(gain=g, lo=lo, hi=hi, censored=False) for g, (lo, hi) in zip((1.0, 10.0, 100.0, 1000.0), brackets)]
    if censored_last:
        pts[-1].update(hi=None, censored=True)
    return pts


def test_a_growing_series_holds_and_a_saturating_one_fails():
    growing = _points([(0.5, 0.6), (1.0, 1.2), (2.1, 2.3), (4.4, 4.6)])
    assert radius_verdict(growing).verdict == HOLDS
    saturating = _points([(0.5, 0.6), (1.0, 1.2), (1.9, 2.1), (2.0, 2.2)])  # the top two overlap
    assert radius_verdict(saturating).verdict == FAILS
    falling = _points([(0.5, 0.6), (1.0, 1.2), (2.1, 2.3), (1.0, 1.1)])
    assert radius_verdict(falling).verdict == FAILS
    # growth that a censored top bracket continues is growth; every bracket censored is no edge seen
    assert radius_verdict(_points([(0.5, 0.6), (1.0, 1.2), (2.1, 2.3), (16.0, None)], censored_last=True)).verdict == HOLDS
    allc = [dict(gain=g, lo=16.0, hi=None, censored=True) for g in (1.0, 10.0)]
    assert radius_verdict(allc).verdict == INCONCLUSIVE
    # growing at the top only: neither
    assert radius_verdict(_points([(1.0, 1.2), (1.0, 1.2), (2.1, 2.3), (4.4, 4.6)])).verdict == INCONCLUSIVE
    assert radius_verdict(_points([(1.0, 1.2)])).verdict == INCONCLUSIVE


def test_the_section_reads_a_search_folder(tmp_path):
    import json

    pts = _points([(0.5, 0.6), (1.0, 1.2)])
    for p in pts:
        p.update(probes=[dict(radius=p["lo"], k=72, n=72), dict(radius=p["hi"], k=60, n=72)], predicted_radius=0.0,
                 predicted_unbounded=False)
    doc = dict(name="x", theorem="thm2", gain_name="k", criterion="attracted", ball=0.05, settle_time=5.0, t1=10.0,
               runs_per_probe=72, torque_limit=None, wall_s=1.0, compile_s=0.5, threshold=0.95, r_max=16.0, points=pts)
    (tmp_path / "search.json").write_text(json.dumps(doc))
    text = radius_section([tmp_path], tmp_path / "radius.png")
    assert "Verdict: holds" in text and "0.6: 60/72" in text and (tmp_path / "radius.png").stat().st_size > 0


def test_the_map_refuses_a_constant_axis():
    from clx.report._verdicts_region import roa_cells

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 2, 200)
    with pytest.raises(ValueError, match="constant"):
        roa_cells(x, np.full(200, 6.1), np.ones(200, bool))
    cells = roa_cells(x, rng.uniform(0, 3, 200), np.ones(200, bool))
    assert cells["n"].sum() == 200


def test_runs_not_attracted_are_told_apart():
    import pandas as pd

    from clx.report._radius import failure_kinds

    runs = pd.DataFrame(dict(attracted=[True, False, False, False, False], status=["ok", "diverged", "ok", "ok", "max_steps"],
                             e_final=[1e-3, np.nan, 0.01, 0.4, np.nan], ball=0.05))
    assert failure_kinds(runs) == dict(failed=2, diverged=1, max_steps=1, late=1, stalled=1)


def test_edges_made_only_of_late_or_out_of_steps_runs_decide_nothing():
    """The same brackets decide when each finite edge has a run that diverged or stalled, and are
    inconclusive when at one gain's edge every miss was still converging at t1 or stopped by the step
    limit (the experiment's edge, not the region's), or when the search did not finish."""
    lost = dict(failed=1, diverged=1, max_steps=0, late=5, stalled=0)
    horizon = dict(failed=3, diverged=0, max_steps=3, late=6, stalled=0)

    def with_kinds(points, kinds):
        return [dict(p, edge_kinds=k) for p, k in zip(points, kinds)]

    growing = _points([(0.5, 0.6), (1.0, 1.2), (2.1, 2.3)])
    assert radius_verdict(with_kinds(growing, [lost] * 3)).verdict == HOLDS
    assert radius_verdict(with_kinds(growing, [dict(lost, diverged=0, stalled=2)] * 3)).verdict == HOLDS
    v = radius_verdict(with_kinds(growing, [lost, horizon, lost]))
    assert v.verdict == INCONCLUSIVE and "edges at 10.0 are not losses" in v.reason and "6 were still converging" in v.reason
    saturating = _points([(1.0, 1.2), (2.1, 2.3), (2.1, 2.3)])
    assert radius_verdict(with_kinds(saturating, [lost] * 3)).verdict == FAILS
    assert radius_verdict(with_kinds(saturating, [lost, lost, horizon])).verdict == INCONCLUSIVE
    unfinished = [dict(p, complete=False) for p in with_kinds(growing, [lost] * 3)]
    assert radius_verdict(unfinished).verdict == INCONCLUSIVE


def test_edge_kinds_read_the_edge_probe_of_its_own_grid_point():
    import pandas as pd

    from clx.report._radius import edge_kinds

    runs = pd.DataFrame(dict(grid_point=[0, 0, 0, 1, 1], radius=[2.0, 4.0, 4.0, 4.0, 4.0],
                             attracted=[False, True, False, False, False], status=["diverged", "ok", "ok", "ok", "ok"],
                             e_final=[np.nan, 1e-3, 0.01, 0.4, 0.01]))
    point = dict(grid_point=0, lo=2.0, hi=4.0, censored=False)
    assert edge_kinds(runs, point, 0.05) == dict(failed=0, diverged=0, max_steps=0, late=1, stalled=0)
    assert edge_kinds(runs, dict(point, grid_point=1), 0.05)["stalled"] == 1
    assert edge_kinds(runs, dict(point, hi=None, censored=True), 0.05) is None


def test_a_report_over_search_folders_alone_gives_their_section(tmp_path):
    import pathlib
    import shutil

    from clx.report._report import report

    shipped = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "results" / "region" / "region_ofb_gradient"
    shutil.copytree(shipped, tmp_path / "search")
    text = report([tmp_path / "search"], out=tmp_path / "report.md").read_text()
    assert "### region-ofb-gradient" in text and "Verdict: inconclusive" in text
    with pytest.raises(FileNotFoundError, match="no results folder"):
        report([tmp_path / "figures"], out=tmp_path / "again.md")  # a folder with neither results nor a search
