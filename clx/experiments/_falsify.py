"""Falsification of a config's claim: the search (``clx.experiments._search``) over the config's
sampled inputs within their declared boxes, on the claim's robustness score
(``clx.simulation._robustness_score``), through the batch's own simulate call
(``_measure.simulate_sample``).

The search space: every input drawn from a bounded distribution, entry by entry: ``uniform`` and
``log_uniform`` over ``[low, high]``, ``relative_uniform`` over ``nominal (1 -+ r)`` (``q0`` inside
the claim's region, ``theta`` within its box, gains and trajectory parameters and perturbation
levels within theirs). Everything else is held at sample 0's value (fixed values, the first grid
point, unbounded distributions, drawn plant-factory arguments, the perturbation waveforms' key, and
with ``sampling.shell`` the shell radii and ``theta``, from which the host places ``q0`` and
``theta_hat0``), and listed as held in ``falsify.json``. A sample's ``m1, m2`` (Property 1, computed on the host)
follow its ``theta`` but are not differentiated: the gradient holds ``kappa``'s dependence on
``theta`` fixed.

The folder: ``falsify.json`` (the search, its exact score, the random-sampling comparison, the
report line), ``history.csv`` (best exact score against simulations, per method),
``counterexample.yaml`` (the best candidate as a config of one run, for ``clx run``) and
``replay/`` (that run: its exact score is the one reported, its trajectory in
``replay/trajectories.nc``). A finished folder is not searched again; one of another search is
refused.
"""

from __future__ import annotations

import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from .._errors import FolderError
from ..report._falsification import falsification_line
from ..report._verdicts import ASYMPTOTIC_REDUCTION, E_ABS_TOL, ZERO_TOL
from ..results._store import read_summary
from ..simulation._robustness_score import SCORE_RULE, envelope_score, final_margin, smooth_envelope_score
from ._jax_setup import prepare_jax
from ._loading import load_config
from ._measure import simulate_sample
from ._runner import run_experiment
from ._sampling import Plan, make_plan, plant_inertia_bounds
from ._search import METHODS, Scores, SearchSpace, search

CLAIMS = ("envelope", "theta_convergence", "tracking")
SMOOTH_TEMPERATURE = 1e-4  # the soft-min's temperature, relative to the envelope's scale kappa |y(0)|
RESULT_FILE = "falsify.json"
_BOXED = ("uniform", "log_uniform", "relative_uniform")


def search_layout(plan: Plan) -> tuple[SearchSpace, list, list]:
    """The box of ``plan``'s bounded inputs (see the module docstring), the layout
    ``[(input name, entry shape, offset)]`` of a point, and the names of the inputs held."""
    names, low, high, layout, held = [], [], [], [], []
    offset = 0
    # shells place q0 and theta_hat0 on the host from the radii and theta: radii and theta are held
    shelled = plan.config.sampling.shell is not None
    for name, (s, shape, _) in plan.inputs_spec.items():
        if s.kind not in _BOXED or name.startswith(("system.", "shell.")) or (shelled and name == "theta"):
            if s.is_random or s.is_grid:
                held.append(name)
            continue
        if s.kind == "relative_uniform":
            nominal = np.broadcast_to(np.asarray(plan.nominals.get(name, plan.system.theta), float), shape)
            r = np.broadcast_to(s.params[0], shape)
            a, b = nominal * (1 - r), nominal * (1 + r)
            lo, hi = np.minimum(a, b), np.maximum(a, b)
        else:
            lo, hi = (np.broadcast_to(np.asarray(v, float), shape) for v in s.params)
        size = int(np.prod(shape, dtype=np.int64))
        layout.append((name, tuple(shape), offset))
        offset += size
        for k, ij in enumerate(np.ndindex(*shape) if shape else [()]):
            names.append(name + (f"[{','.join(map(str, ij))}]" if shape else ""))
            low.append(np.asarray(lo).reshape(-1)[k])
            high.append(np.asarray(hi).reshape(-1)[k])
    return SearchSpace(tuple(names), np.asarray(low), np.asarray(high)), layout, held


def claim_score(claim: str, plan: Plan, inputs: dict, temperature: float = SMOOTH_TEMPERATURE):
    """``(exact, smooth)`` robustness score of ``claim`` for one sample's inputs (traceable)."""
    run = simulate_sample(plan, inputs)
    sol = run.sol
    if claim == "envelope":
        exact = envelope_score(sol.ts, sol.y_norm, run.kappa, run.rate)
        tau = temperature * run.kappa * jnp.where(jnp.isfinite(sol.y_norm[0]), sol.y_norm[0], 1.0)
        return exact, smooth_envelope_score(sol.ts, sol.y_norm, run.kappa, run.rate, tau)
    if claim == "theta_convergence":
        value = jnp.linalg.norm(sol.theta_tilde[-1])
        bound = ZERO_TOL * jnp.linalg.norm(inputs["theta"])
    elif claim == "tracking":
        value = jnp.linalg.norm(sol.e[-1])
        bound = jnp.maximum(ASYMPTOTIC_REDUCTION * jnp.linalg.norm(sol.e[0]), E_ABS_TOL)
    else:
        raise ValueError(f"unknown claim {claim!r}; allowed: {', '.join(CLAIMS)}")
    exact = final_margin(value, bound)
    return exact, jnp.where(jnp.isfinite(exact), exact, -1e6 * (1.0 + jnp.abs(bound)))


def summary_score(claim: str, table) -> np.ndarray:
    """The exact score of ``claim`` for each row of a summary table (what ``clx run`` measured)."""
    if claim == "envelope":
        return np.asarray(table["envelope_margin"], float)
    if claim == "theta_convergence":
        theta = table[[c for c in table.columns if c.startswith("theta_") and c[6:].isdigit()]].to_numpy(float)
        return np.asarray(final_margin(table["theta_tilde_final"].to_numpy(float),
                                       ZERO_TOL * np.linalg.norm(theta, axis=1)))
    bound = np.maximum(ASYMPTOTIC_REDUCTION * table["e0"].to_numpy(float), E_ABS_TOL)
    return np.asarray(final_margin(table["e_final"].to_numpy(float), bound))


class ConfigScores:
    """The exact and smooth scores of a claim on batches of points of the search box: one jitted,
    vmapped program each, for a fixed batch size (a smaller batch is padded, the padding dropped)."""

    def __init__(self, plan: Plan, claim: str, layout: list, batch: int, temperature: float = SMOOTH_TEMPERATURE):
        self.plan, self.layout, self.batch = plan, layout, int(batch)
        base = plan.sample_inputs(np.zeros(1, np.int64))
        self.base = {k: v[0] for k, v in base.items() if k not in ("m1", "m2")}
        self.base_theta = np.asarray(base["theta"][0], float)

        def inputs_of(x, m1, m2):
            inputs = {k: jnp.asarray(v) for k, v in self.base.items()}
            for name, shape, start in layout:
                inputs[name] = x[start:start + int(np.prod(shape, dtype=np.int64))].reshape(shape)
            if plan.config.sampling.q0_relative_to_desired and any(n == "q0" for n, _, _ in layout):
                inputs["q0"] = inputs["q0"] + plan.sample_trajectory(inputs).position(0.0)
            return dict(inputs, m1=m1, m2=m2)

        def scores(x, m1, m2):
            return claim_score(claim, plan, inputs_of(x, m1, m2), temperature)

        def smooth(x, m1, m2):
            exact, value = scores(x, m1, m2)
            return value, exact

        self._exact = jax.jit(jax.vmap(lambda x, m1, m2: scores(x, m1, m2)[0]))
        self._grad = jax.jit(jax.vmap(jax.value_and_grad(smooth, has_aux=True)))

    def _args(self, X):
        X = np.atleast_2d(np.asarray(X, float))
        n = len(X)
        if n > self.batch:
            raise ValueError(f"a batch of {n} points, more than the compiled {self.batch}")
        X = np.concatenate([X, np.repeat(X[-1:], self.batch - n, axis=0)])
        thetas = np.repeat(self.base_theta[None], self.batch, axis=0)
        for name, shape, start in self.layout:
            if name == "theta":
                thetas = X[:, start:start + self.plan.p]
        m1, m2 = plant_inertia_bounds(self.plan.system, thetas, self.plan.bounds_cache)
        return n, (jnp.asarray(X), jnp.asarray(m1), jnp.asarray(m2))

    def exact(self, X) -> np.ndarray:
        n, args = self._args(X)
        return np.asarray(self._exact(*args), float)[:n]

    def smooth_grad(self, X):
        n, args = self._args(X)
        (value, exact), grad = self._grad(*args)
        return np.asarray(value, float)[:n], np.asarray(grad, float)[:n], np.asarray(exact, float)[:n]

    def as_scores(self) -> Scores:
        return Scores(exact=self.exact, smooth_grad=self.smooth_grad)


def counterexample_config(plan: Plan, layout: list, x: np.ndarray) -> dict:
    """The config of one run at point ``x``: the searched inputs fixed to ``x``'s values, the
    grid axes at their first point, everything else (the seed, the held draws) as in ``plan``."""
    d = plan.config.to_dict()
    d.update(name=f"{d['name']}-counterexample", n_samples=1, chunk_size=1)
    d["description"] = f"the best candidate of a falsification search of {plan.config.name}"
    d["output"]["plots"] = False
    for name, (s, shape, _) in plan.inputs_spec.items():
        if s.is_grid:
            _put(d, name, np.asarray(s.params[0], float))
    for name, shape, start in layout:
        _put(d, name, np.asarray(x[start:start + int(np.prod(shape, dtype=np.int64))], float).reshape(shape))
    return d


def _put(d: dict, name: str, value: np.ndarray) -> None:
    value = value.tolist() if value.ndim else float(value)
    if name.startswith("gain."):
        d["controller"]["gains"][name[5:]] = value
    elif name.startswith("trajectory."):
        d["trajectory"][name[11:]] = value
    elif name.startswith("perturbation."):
        d["perturbation"][name[13:]] = value
    elif name.startswith("system."):
        d["system"].setdefault("params", {})[name[7:]] = value
    else:
        d["sampling"][name] = value


def worst_runs(plan: Plan, layout: list, claim: str, folder, count: int) -> np.ndarray:
    """The points of the ``count`` runs of a results folder (a Monte Carlo of the same inputs)
    with the lowest exact score of ``claim``: where the gradient search starts."""
    if plan.config.sampling.q0_relative_to_desired:
        raise ValueError("starting from a results folder needs q0 as sampled (q0_relative_to_desired is on)")
    size = sum(int(np.prod(shape, dtype=np.int64)) for _, shape, _ in layout)
    where = {name: np.full((1,) + shape, -1.0) for name, (_, shape, _) in plan.inputs_spec.items()}
    where.update({name: np.arange(start, start + int(np.prod(shape, dtype=np.int64)), dtype=float).reshape((1,) + shape)
                  for name, shape, start in layout})  # each searched entry's column -> its coordinate
    columns = {col: int(v[0]) for col, v in plan.input_columns(where).items() if v[0] >= 0}
    table = read_summary(folder, columns=None)
    missing = sorted(set(columns) - set(table.columns))
    if missing:
        raise ValueError(f"{folder}: its summary has no column {missing[0]!r}: not a run of these inputs")
    order = np.argsort(np.nan_to_num(summary_score(claim, table), nan=np.inf), kind="stable")[:count]
    X = np.empty((len(order), size))
    for col, i in columns.items():
        X[:, i] = table[col].to_numpy(float)[order]
    return X


def replay_score(claim: str, folder) -> float:
    """The exact score of ``claim`` in a one-run results folder (a replayed counterexample)."""
    table = read_summary(folder, columns=None)
    return float(summary_score(claim, table)[0])


def falsify(config, out, *, claim: str = "envelope", method: str = "gradient", budget: int = 200, seed: int = 0,
            compare_random: bool = True, overrides=(), batch: int | None = None, starts=None,
            temperature: float = SMOOTH_TEMPERATURE, starts_from=None, **options) -> pathlib.Path:
    """Search ``config``'s bounded inputs for a counterexample to ``claim`` (``CLAIMS``) with
    ``method`` (``gradient``, ``cmaes``, ``random``) within ``budget`` simulations, then replay
    the best candidate with ``clx run`` and write the folder ``out`` (module docstring). With
    ``compare_random``, random sampling gets the same budget. ``starts``: the gradient method's
    start points (rows of the box); ``starts_from``: a results folder of the same inputs, whose
    ``batch`` worst runs (lowest exact score) are the starts. ``options`` go to the search
    (``clx.experiments.search``, e.g. ``stop_at_counterexample=False``). Returns ``out``."""
    if claim not in CLAIMS:
        raise ValueError(f"unknown claim {claim!r}; allowed: {', '.join(CLAIMS)}")
    if method not in METHODS:
        raise ValueError(f"unknown search method {method!r}; allowed: {', '.join(METHODS)}")
    if not int(budget) >= 1:
        raise ValueError(f"the simulation budget must be a positive integer, got {budget}")
    prepare_jax()  # the XLA flag before the first computation, then float64
    cfg = load_config(config, overrides)
    out = pathlib.Path(out)
    request = dict(fingerprint=cfg.fingerprint(), claim=claim, method=method, budget=int(budget), seed=int(seed),
                   compare_random=bool(compare_random), temperature=float(temperature),
                   starts_from=None if starts_from is None else str(starts_from),
                   options={k: v for k, v in sorted(options.items()) if isinstance(v, (bool, int, float, str))})
    done = _finished(out, request)
    if done:
        return out
    plan = make_plan(cfg, out / "replay")
    space, layout, held = search_layout(plan)
    batch = int(batch or options.get("restarts") or options.get("population") or 16)
    scorer = ConfigScores(plan, claim, layout, batch, temperature)
    option = dict(options)
    if method == "gradient":
        option.setdefault("restarts", batch)
        if starts_from is not None:
            starts = worst_runs(plan, layout, claim, starts_from, batch)
        if starts is not None:
            option["starts"] = starts
    elif method == "cmaes":
        option.setdefault("population", batch)
    else:
        option.setdefault("batch", batch)
    best = search(method, space, scorer.as_scores(), budget, seed=seed, **option)
    runs = [best]
    if compare_random and method != "random":
        runs.append(search("random", space, scorer.as_scores(), budget, seed=seed, batch=batch))
    out.mkdir(parents=True, exist_ok=True)
    replay = counterexample_config(plan, layout, best.best_x)
    (out / "counterexample.yaml").write_text(yaml.safe_dump(replay, sort_keys=False))
    folder = run_experiment(out / "counterexample.yaml", out / "replay", progress=False)
    exact = replay_score(claim, folder)
    _write_history(out, runs)
    result = dict(
        request, config_name=cfg.name, space=dict(names=list(space.names), low=space.low.tolist(),
                                                 high=space.high.tolist()), held=held,
        search=best.to_dict(), exact_score=exact, search_score=best.best_score,
        counterexample=bool(exact < 0), replay="counterexample.yaml", score_rule=SCORE_RULE,
        random=runs[1].to_dict() if len(runs) > 1 else None,
        random_simulations_to_best=(runs[1].simulations_to(best.best_score) if len(runs) > 1 else None),
    )
    result["line"] = falsification_line(result)
    (out / RESULT_FILE).write_text(json.dumps(_finite(result), indent=2))
    return out


def _finished(out: pathlib.Path, request: dict) -> bool:
    path = out / RESULT_FILE
    if not path.exists():
        return False
    old = json.loads(path.read_text())
    differs = [k for k, v in request.items() if old.get(k) != v]
    if differs:
        raise FolderError([(k, f"the folder {out} holds a search with {k} = {old.get(k)!r}, not {request[k]!r}; "
                               "use another --out") for k in differs])
    return True


def _write_history(out: pathlib.Path, runs) -> None:
    lines = ["method,simulations,best_score"]
    for r in runs:
        lines += [f"{r.method},{s},{b!r}" for s, b in zip(r.history_simulations.tolist(), r.history_best.tolist())]
    (out / "history.csv").write_text("\n".join(lines) + "\n")


def _finite(x):
    """JSON has no infinities: they are written as the strings ``inf`` / ``-inf``."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x
