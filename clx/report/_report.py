"""``clx report DIR [DIR...]``: per claim of the paper, what it states, the criterion (fixed in
``clx.report._verdicts`` before any run), the measured evidence and a ``Verdict:`` line; per user's
folder (no ``report:`` section in its config), its own claim judged the same way. Over users'
folders only, no paper section is written.

Each DIR is a results folder (it holds ``summary.parquet``) or a folder whose sub-folders are.
The report reads the results store only (``clx.report._inputs``: the summary, the time series,
the manifest's run facts, the recorded config text); its numbers come from
``clx.report._analysis``, its words from ``clx.report._text``, its sections from
``clx.report._sections`` / ``clx.report._stack_sections`` and its figures from ``clx.report._plots``. It is written
to ``DIR/report.md`` of the first DIR (or ``--out``), its figures to ``figures/`` beside it.
"""

from __future__ import annotations

import pathlib

import click

from . import _sections as S
from .._errors import ConfigError
from ._falsification import falsification_section, find_falsifications, folders_holding
from ._inputs import MissingFactsError, load_folders
from ._lyapunov_section import lyapunov_section
from ._radius import RADIUS_PLOT, SEARCH_FILE, radius_section
from ._robustness import robustness, what_holds
from ._stack_sections import stack
from ._text import Writer
from ._user_sections import user_claims, user_folders

THEOREMS = ("thm1", "thm2", "thm3")


def write_report(rep: Writer) -> pathlib.Path:
    """The paper's sections when a paper folder (one with a ``report:`` section) is among the
    inputs, then one section per user's folder (``clx.report._user_sections``), the radius searches and
    the counterexample searches found beside them, then the summary."""
    paper = len(user_folders(rep)) < len(rep.folders)
    S.header(rep, paper)
    if paper:
        for key in THEOREMS:
            S.theorem(rep, key)
        stack(rep)
        S.semiglobal(rep)
    if getattr(rep, "searches", []):  # clx search folders: R*(gain) with its verdict
        rep.w(radius_section(rep.searches, rep.figdir / RADIUS_PLOT))
    if paper:
        S.baselines(rep)
        S.bound_check(rep)
    lyapunov_section(rep)
    if paper:
        robustness(rep)
        what_holds(rep)
        S.paper_flaws(rep)
    user_claims(rep)
    falsification_section(rep, getattr(rep, "falsifications", []))
    S.summary(rep)
    rep.out.write_text("\n".join(rep.lines) + "\n")
    return rep.out


def find_searches(dirs) -> list[pathlib.Path]:
    """The radius-search folders (``clx search``: a ``search.json``) in or under ``dirs``."""
    return folders_holding(dirs, SEARCH_FILE)


def report(dirs, out=None) -> pathlib.Path:
    """Write the verdict report over the results folders in ``dirs`` (and the ``clx search`` /
    ``clx falsify`` folders among them); return its path. Raises ``FileNotFoundError`` when there is
    neither a results folder nor a search, ``MissingFactsError`` for a folder
    written before the run recorded its facts."""
    dirs = [pathlib.Path(d) for d in dirs]
    if not dirs:
        raise ValueError("give at least one results folder")
    falsifications, searches = find_falsifications(dirs), find_searches(dirs)
    try:
        folders = load_folders(dirs)
    except FileNotFoundError:
        if not (falsifications or searches):
            raise
        folders = []  # only searches: their sections and nothing else
    out = pathlib.Path(out) if out is not None else dirs[0] / "report.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    rep = Writer(folders, out)
    rep.falsifications = falsifications  # clx falsify folders: a line per searched claim
    rep.searches = searches  # clx search folders: R*(gain)
    return write_report(rep)


@click.command("report")
@click.argument("dirs", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="report file (default DIR/report.md of the first DIR); figures go to figures/ beside it")
def report_command(dirs, out):
    """Verdicts on the paper's claims and on users' own claims from results folders DIRS (each a results
    folder or a parent of some)."""
    try:
        path = report(dirs, out)
    except (FileNotFoundError, MissingFactsError, ConfigError) as err:
        raise click.ClickException(str(err)) from None
    except OSError as err:  # the report or its figures cannot be written
        raise click.ClickException(f"cannot write the report: {err.strerror or err} ({err.filename or out})") from None
    text = path.read_text()
    n = sum(1 for line in text.splitlines() if line.startswith("Verdict: "))
    click.echo(f"wrote {path} ({n} verdicts)")
