"""Falsification: the robustness scores against the verdict's own envelope test, the search on a
system with a known worst case, a claim that holds by construction, the folder's refusal of
another search; behind ``slow``: the score's gradient through ``simulate`` against central finite
differences, and a replayed counterexample's exact score bit for bit."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import yaml

import clx
import clx.experiments as ex
from clx.simulation._decay import envelope_violation_time
from clx.simulation._robustness_score import envelope_score, smooth_envelope_score, soft_min

from helpers import falsify_config

# -- the exact score is negative exactly when the envelope test finds a violation


def _series(rng, T=40):
    ts = np.linspace(0.0, 10.0, T)
    y = np.abs(rng.normal(size=T)) * np.exp(-rng.uniform(0.0, 1.0) * ts) + rng.uniform(0, 0.05)
    return ts, y


def test_envelope_score_sign_is_the_envelope_test():
    rng = np.random.default_rng(0)
    both = {True: 0, False: 0}
    for k in range(200):
        ts, y = _series(rng)
        kappa, rate = rng.uniform(0.5, 3.0), rng.uniform(0.05, 1.0)
        if k % 10 == 0:  # a point exactly on the envelope: not a violation (the test's ">")
            y[7] = kappa * y[0] * np.exp(-rate * ts[7])
        if k % 25 == 1:  # a diverged run: a non-finite point violates
            y[20:] = np.nan
        violated = bool(np.isfinite(envelope_violation_time(ts, y, kappa, rate)))
        score = float(envelope_score(ts, y, kappa, rate))
        assert (score < 0) == violated, (k, score)
        both[violated] += 1
        # the independent route: numpy's minimum of the margins
        margins = kappa * y[0] * np.exp(-rate * ts[1:]) - y[1:]
        expected = -np.inf if not np.all(np.isfinite(y)) else margins.min()
        assert score == pytest.approx(expected, rel=1e-12, abs=1e-15)
        # the smooth score: never above the exact one, at most tau log T below it
        tau = 1e-3
        smooth = float(smooth_envelope_score(ts, y, kappa, rate, tau))
        if np.isfinite(score):
            assert score - tau * np.log(len(ts)) - 1e-12 <= smooth <= score + 1e-12
    assert both[True] >= 20 and both[False] >= 20  # both kinds of run were seen
    # undefined constants: no score, as the envelope test gives no time
    assert np.isnan(float(envelope_score(ts, y, np.nan, 0.5)))


def test_soft_min_excluded_entries_take_no_part():
    v = jnp.array([3.0, 1.0, 2.0, -5.0])
    where = jnp.array([True, True, True, False])
    assert float(soft_min(v, 1e-3, where)) == pytest.approx(1.0, abs=1e-2)
    g = jax.grad(lambda v: soft_min(v, 1e-3, where))(v)
    assert np.all(np.isfinite(g)) and float(g[3]) == 0.0


# -- a linear system with a known worst case: the largest transient growth of x' = A x


def _nonnormal(n=6):
    return -0.5 * np.eye(n) + np.diag(np.full(n - 1, 2.0), 1)


def _growth_scores(A, ts, bound):
    """Score of the claim |x(t)| <= bound for x0 = v / |v| (v in the box [-1, 1]^n), the run's
    flow exp(A t) computed on the saved grid: the same public scores and search as a config's."""
    Phi = jnp.stack([jax.scipy.linalg.expm(jnp.asarray(A) * t) for t in ts])

    def scores(v):
        x = Phi @ (v / jnp.linalg.norm(v))
        margin = bound - jnp.linalg.norm(x, axis=-1)
        return jnp.min(margin), soft_min(margin, 1e-3)

    exact = jax.jit(jax.vmap(lambda v: scores(v)[0]))
    grad = jax.jit(jax.vmap(jax.value_and_grad(lambda v: scores(v)[::-1], has_aux=True)))

    def smooth_grad(X):
        (value, ex_), g = grad(jnp.asarray(X))
        return np.asarray(value), np.asarray(g), np.asarray(ex_)

    return ex.Scores(exact=lambda X: np.asarray(exact(jnp.asarray(X))), smooth_grad=smooth_grad)


def _known_growth(A, ts):  # scipy: the largest singular value of expm(A t), over the grid
    return max(np.linalg.svd(scipy.linalg.expm(A * t), compute_uv=False)[0] for t in ts)


def test_search_finds_the_known_transient_growth():
    A, ts = _nonnormal(), np.linspace(0.0, 4.0, 41)
    known = _known_growth(A, ts)
    space = ex.SearchSpace(tuple(f"v[{i}]" for i in range(6)), -np.ones(6), np.ones(6))
    scores = _growth_scores(A, ts, bound=1.0)  # "no transient growth": false for a non-normal A
    budget = 96
    grad = ex.search("gradient", space, scores, budget, seed=0, restarts=8, learning_rate=0.1,
                     stop_at_counterexample=False)
    rnd = ex.search("random", space, scores, budget, seed=0, batch=32)
    found, random_found = 1.0 - grad.best_score, 1.0 - rnd.best_score
    print(f"known growth {known:.6g}; gradient {found:.6g} ({grad.simulations} simulations); "
          f"random {random_found:.6g} ({rnd.simulations})")
    assert grad.simulations == rnd.simulations == budget
    assert abs(found - known) <= 0.01 * known
    assert found <= known * (1 + 1e-9)  # never above the true maximum on the grid
    assert random_found < 0.99 * known  # random sampling does not come as close
    assert grad.first_counterexample == 1  # every run violates "no growth": the first one already


def test_cmaes_finds_the_known_transient_growth():
    A, ts = _nonnormal(4), np.linspace(0.0, 4.0, 41)
    known = _known_growth(A, ts)
    space = ex.SearchSpace(tuple(f"v[{i}]" for i in range(4)), -np.ones(4), np.ones(4))
    best = ex.search("cmaes", space, _growth_scores(A, ts, 1.0), 400, seed=0, stop_at_counterexample=False)
    assert abs((1.0 - best.best_score) - known) <= 0.01 * known


def test_a_claim_that_holds_by_construction_gives_no_counterexample():
    A, ts = _nonnormal(4), np.linspace(0.0, 4.0, 41)
    known = _known_growth(A, ts)
    bound = 2.0 * known  # holds for every x0 by construction, margin >= known
    space = ex.SearchSpace(tuple(f"v[{i}]" for i in range(4)), -np.ones(4), np.ones(4))
    for method in ("gradient", "cmaes", "random"):
        best = ex.search(method, space, _growth_scores(A, ts, bound), 64, seed=1)
        assert best.first_counterexample is None and best.simulations == 64
        assert best.best_score >= bound - known * (1 + 1e-9)  # the margin it reports is a true margin
        assert best.best_score > 0.5 * known


def test_search_refuses_bad_requests():
    space = ex.SearchSpace(("a",), np.zeros(1), np.ones(1))
    scores = ex.Scores(exact=lambda X: np.ones(len(X)))
    with pytest.raises(ValueError, match="unknown search method"):
        ex.search("anneal", space, scores, 10)
    with pytest.raises(ValueError, match="budget"):
        ex.search("random", space, scores, 0)
    with pytest.raises(ValueError, match="differentiable"):
        ex.search("gradient", space, scores, 10)
    with pytest.raises(ValueError, match="low <= high"):
        ex.SearchSpace(("a",), np.ones(1), np.zeros(1))


def test_a_finished_folder_of_another_search_is_refused(tmp_path):
    cfg = ex.load_config(falsify_config())
    (tmp_path / "falsify.json").write_text(json.dumps(dict(
        fingerprint="another", claim="envelope", method="random", budget=4, seed=0, compare_random=True,
        temperature=1e-4, starts_from=None, options={})))
    with pytest.raises(clx.experiments.ConfigError, match="fingerprint"):
        ex.falsify(cfg, tmp_path, method="random", budget=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["falsify.json"]  # nothing was computed


def test_report_line_per_falsification(tmp_path):
    from clx.report._falsification import falsification_line, find_falsifications, is_replay

    base = dict(claim="envelope", method="gradient", config_name="c", replay="counterexample.yaml",
                search=dict(simulations=40, first_counterexample=12), random=dict(best_score=0.5),
                random_simulations_to_best=None)
    refuted = falsification_line(dict(base, exact_score=-0.25))
    assert "refuted by a counterexample after 12 simulations" in refuted and "counterexample.yaml" in refuted
    held = falsification_line(dict(base, exact_score=0.75, search=dict(simulations=40, first_counterexample=None)))
    assert "no counterexample in 40 simulations (best margin 0.75)" in held
    assert "diverged" not in falsification_line(dict(base, exact_score="-inf"))  # a diverged run: -inf refutes
    assert "refuted" in falsification_line(dict(base, exact_score="-inf"))
    (tmp_path / "f" / "replay").mkdir(parents=True)
    (tmp_path / "f" / "falsify.json").write_text(json.dumps(dict(base, exact_score=1.0)))
    assert is_replay(tmp_path / "f" / "replay") and not is_replay(tmp_path / "f")
    assert [p.name for p, _ in find_falsifications([tmp_path])] == ["f"]


def test_starts_from_a_results_folder_are_its_worst_runs(tmp_path):
    import pandas as pd

    from clx.experiments._falsify import search_layout, worst_runs

    plan = ex.make_plan(ex.load_config(falsify_config()), "unused")
    space, layout, _ = search_layout(plan)
    rng = np.random.default_rng(0)
    X = space.point(rng.uniform(size=(5, space.dim)))
    margin = np.array([3.0, -1.0, np.nan, 0.5, -2.0])
    cols = {name.replace("[", "_").replace("]", "").replace("gain.", ""): X[:, i] for i, name in enumerate(space.names)}
    pd.DataFrame(dict(cols, envelope_margin=margin)).to_parquet(tmp_path / "summary.parquet")
    starts = worst_runs(plan, layout, "envelope", tmp_path, 2)
    assert starts.tolist() == X[[4, 1]].tolist()  # lowest exact score first, each coordinate from its column


# -- behind slow: the gradient through simulate, and the replay


@pytest.mark.slow
def test_smooth_score_gradient_matches_central_differences():
    from clx.experiments._falsify import ConfigScores, search_layout

    plan = ex.make_plan(ex.load_config(falsify_config()), "unused")
    space, layout, _ = search_layout(plan)
    scorer = ConfigScores(plan, "envelope", layout, batch=1)
    x = 0.5 * (space.low + space.high) + 0.1 * (space.high - space.low)
    _, grad, _ = scorer.smooth_grad(x[None])
    names = list(space.names)
    for name in ("q0[0]", "theta[3]", "gain.kp"):  # an initial condition, a theta entry, a gain
        i = names.index(name)
        h = 1e-4 * max(1.0, abs(x[i]))
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] -= h
        value_up, _, _ = scorer.smooth_grad(up[None])
        value_down, _, _ = scorer.smooth_grad(down[None])
        fd = (value_up[0] - value_down[0]) / (2 * h)
        # the gradient is the discrete solve's; the differences also see the step control move
        # (tolerance 1e-8 on a score of ~1e2): agreement to 1e-3 relative, not to rounding
        assert grad[0, i] == pytest.approx(fd, rel=1e-3, abs=1e-8), name
        assert abs(fd) > 1e-3  # the entry moves the score: a lost gradient (zero) would fail


@pytest.mark.slow
def test_replayed_counterexample_gives_the_same_exact_score(tmp_path):
    out = ex.falsify(falsify_config(), tmp_path / "f", method="random", budget=2, batch=2, compare_random=False)
    result = json.loads((out / "falsify.json").read_text())
    again = ex.run(out / "counterexample.yaml", tmp_path / "again", progress=False)
    table = ex.read_summary(again, columns=None)
    assert float(table["envelope_margin"].iloc[0]) == float(result["exact_score"])  # bit for bit
    # the search's own evaluation (another program: equal to rounding)
    assert float(result["search_score"]) == pytest.approx(float(result["exact_score"]), rel=1e-9)
    replay = yaml.safe_load((out / "counterexample.yaml").read_text())
    assert replay["sampling"]["q0"] == result["search"]["best_x"][:2]  # the candidate, digit for digit
    # a finished folder is not searched again
    mtime = (out / "falsify.json").stat().st_mtime_ns
    ex.falsify(falsify_config(), tmp_path / "f", method="random", budget=2, batch=2, compare_random=False)
    assert (out / "falsify.json").stat().st_mtime_ns == mtime


def test_a_shelled_config_holds_its_radii_and_theta():
    """With sampling.shell the host places q0 and theta_hat0 from the radii and theta: the search
    would move neither, so both are held, never searched (here nothing is left to search)."""
    from clx.experiments._falsify import search_layout
    from clx.experiments._loading import load_config
    from clx.experiments._sampling import make_plan

    root = pathlib.Path(__file__).resolve().parents[1]
    plan = make_plan(load_config(root / "configs" / "region_ofb_gradient.yaml", ["n_samples=72", "chunk_size=72"]), "/tmp/unused")
    with pytest.raises(ValueError, match="the search space is empty"):  # theta, its only box, is held
        search_layout(plan)
