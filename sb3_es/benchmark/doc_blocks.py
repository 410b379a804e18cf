"""Generated blocks in the hand-written docs: ``report --update-docs ROOT`` rewrites what lies between the markers.

* ``ROOT/README.md``: ``<!-- headline:start -->`` ... ``<!-- headline:end -->``, the headline table (the paper's
  metric beside the paper's value, per env and algorithm);
* ``ROOT/docs/<algo>.md`` for the three ES: ``<!-- results:start -->`` ... ``<!-- results:end -->``, one sentence
  with that algorithm's cells.

The text outside the markers is left as it is; a file without its markers is an error (nothing is written).
"""

from __future__ import annotations

import re
from pathlib import Path

from sb3_es.benchmark.paper import PAPER

#: the ES whose docs pages carry a results block (the page is docs/<algo>.md)
ALGO_PAGES = ("csa_es", "sep_cma_es", "cma_es")


def _fmt(value: float) -> str:
    return f"{value:.0f}"


def seeds_text(n_seeds: int | str) -> str:
    """``"1 seed"``, ``"3 seeds"``: the seed count as the docs and the curve legends print it."""
    n = int(n_seeds)
    return f"{n} seed" if n == 1 else f"{n} seeds"


def algo_sentence(summary: list[dict], algo: str) -> str:
    """The results block of an algorithm's page: its cells, in the paper's env order.

    :param summary: the report's summary rows, those at the paper's budget only
    :param algo: one of :data:`ALGO_PAGES`
    """
    cells = {r["env"]: r for r in summary if r["algo"] == algo}
    parts = []
    for env in PAPER:
        r = cells.get(env)
        if r is None:
            continue
        paper = r["paper_max_return"]
        paper_text = "" if paper in (None, "") else f"paper {_fmt(float(paper))}, "
        value = _fmt(float(r["max_return_best_candidate_mean"]))
        if int(r["n_seeds"]) > 1:  # one seed has no spread
            value += f" ± {_fmt(float(r['max_return_best_candidate_std']))}"
        parts.append(f"{env} {value} ({paper_text}{seeds_text(r['n_seeds'])})")
    body = "; ".join(parts) if parts else "no runs recorded yet"
    return (
        "At the paper's budgets (`python -m sb3_es.benchmark`, the paper's metric: max over evaluations of the better "
        "of the mean policy and the best candidate, median of 10 test episodes, mean ± std over seeds; full tables, "
        f"curves and the reading of every gap in [results/README.md](results/README.md)): {body}."
    )


def replace_block(path: Path, name: str, content: str) -> str:
    """The text of ``path`` with the block ``name`` replaced by ``content``; ValueError if its markers are missing."""
    text = path.read_text()
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    pattern = re.compile(re.escape(start) + r"\n.*?" + re.escape(end), re.DOTALL)
    if len(pattern.findall(text)) != 1:
        raise ValueError(f"{path} must contain exactly one '{start}' ... '{end}' block (each marker on its own line)")
    return pattern.sub(lambda _: f"{start}\n{content.rstrip()}\n{end}", text)


def update_docs(root: Path, summary: list[dict], headline: str) -> list[Path]:
    """Rewrite the generated blocks under ``root``; every file is checked before any is written.

    :param root: the repository root (holding README.md and docs/)
    :param summary: the report's summary rows at the paper's budget
    :param headline: the headline table (markdown)
    :return: the files written
    """
    texts = {root / "README.md": replace_block(root / "README.md", "headline", headline)}
    for algo in ALGO_PAGES:
        page = root / "docs" / f"{algo}.md"
        texts[page] = replace_block(page, "results", algo_sentence(summary, algo))
    for path, text in texts.items():
        path.write_text(text)
    return list(texts)
