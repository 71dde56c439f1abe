"""Falsification results in the report: one line per searched claim, separate from the
statistical fractions. A falsification folder (``clx falsify``) holds ``falsify.json``; its
``replay/`` run is the counterexample's own results folder, never a statistical batch.
"""

from __future__ import annotations

import json
import pathlib

RESULT_FILE = "falsify.json"

FALSIFICATION_RULE = (
    "A search for a counterexample (clx falsify) minimises the claim's robustness score (negative = violated) over "
    "the config's sampled inputs within their declared boxes, within a simulation budget; the best candidate is "
    "replayed with clx run and judged by its exact score. A negative exact score refutes the claim (one run is "
    "enough for a 'for all' statement); a positive one refutes nothing and says only how close the search came."
)


def _number(x) -> float:
    return float(x)  # falsify.json writes the infinities as the strings "inf" / "-inf"


def falsification_line(result: dict) -> str:
    """``refuted by a counterexample after K simulations (replay: ...)`` or ``no counterexample in
    K simulations (best margin m)``, from a ``falsify.json`` record."""
    search = result["search"]
    exact = _number(result["exact_score"])
    head = f"{result['claim']} ({result['method']}, {result.get('config_name', '?')})"
    if exact < 0:
        k = search.get("first_counterexample") or search["simulations"]
        text = (f"{head}: refuted by a counterexample after {k} simulations (exact score {exact:.4g}; replay: "
                f"clx run {result['replay']})")
    else:
        text = f"{head}: no counterexample in {search['simulations']} simulations (best margin {exact:.4g})"
    rnd = result.get("random")
    if rnd:
        reached = result.get("random_simulations_to_best")
        text += (f"; random sampling, same budget: best {_number(rnd['best_score']):.4g}"
                 + (f", reached the search's best after {reached}" if reached else ", never reached the search's best"))
    return text


def is_replay(folder: pathlib.Path) -> bool:
    """Whether a results folder is the replay of a falsification's counterexample."""
    return (pathlib.Path(folder).parent / RESULT_FILE).exists()


def folders_holding(dirs, name: str) -> list[pathlib.Path]:
    """The folders in or under ``dirs`` that hold a file ``name`` (a folder itself, else those below it)."""
    found = []
    for d in map(pathlib.Path, dirs):
        found += [d] if (d / name).exists() else [p.parent for p in sorted(d.rglob(name))]
    return found


def find_falsifications(dirs) -> list[tuple[pathlib.Path, dict]]:
    """The falsification folders in or under ``dirs`` and their records."""
    return [(d, json.loads((d / RESULT_FILE).read_text())) for d in folders_holding(dirs, RESULT_FILE)]


def falsification_section(rep, found) -> None:
    """The report's section: the rule, then one line per falsification folder."""
    if not found:
        return
    rep.w("## Counterexamples searched for", "", FALSIFICATION_RULE, "")
    for folder, result in found:
        rep.w(f"- {falsification_line(result)} [`{rep.rel(folder)}`]")
    rep.w("")
