"""Where each Table 2 peer wins: from the report's rows at the paper's budget, each task's columns ranked by
our max average return beside the paper's ranking of the same columns, then each peer against DISC.

Only tasks where DISC and at least one peer ran to the budget with the paper's settings are ranked: a
ranking over the columns that ran, never against a "no run" cell.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from discrl.analysis.runs import PAPER_TABLE2, TABLE2_COLUMNS, paper_column

__all__ = ["winners_markdown"]


def _ranking(scores: Mapping[str, float]) -> str:
    """``SAC 3,401 > DISC 3,286``: the columns best first, each with its score."""
    return " > ".join(f"{c} {scores[c]:,.0f}" for c in sorted(scores, key=lambda c: -scores[c]))


def _tasks(tasks: Sequence[str]) -> str:
    return f" ({', '.join(tasks)})" if tasks else ""


def winners_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Per task, ours and the paper's ranking of the columns that ran; per peer, the tasks where it beats DISC
    here and where it did in the paper, among the tasks where both ran here."""
    ours = {(r["env"], paper_column(r["algorithm"])): float(r["max_average_return"]) for r in rows if r["paper"]}
    ranked: dict[str, dict[str, float]] = {}
    for task in sorted(PAPER_TABLE2):
        ran = {c: ours[(task, c)] for c in TABLE2_COLUMNS if (task, c) in ours}
        if "DISC" in ran and len(ran) > 1:
            ranked[task] = ran
    if not ranked:
        return ("No task has DISC and a peer at the paper's budget yet: which peer wins where is not measured "
                "here; the cells with no run are the runs still to come.")
    lines = ["Where each peer wins, by max average return at the paper's budget (ours, then the paper's, over "
             "the columns that ran here):", ""]
    lines += [f"- **{task}**: ours {_ranking(ran)}; the paper's "
              f"{_ranking({c: PAPER_TABLE2[task][c] for c in ran})}" for task, ran in ranked.items()]
    lines.append("")
    for peer in TABLE2_COLUMNS[1:]:
        both = [t for t, ran in ranked.items() if peer in ran]
        if not both:
            continue
        here = [t for t in both if ranked[t][peer] > ranked[t]["DISC"]]
        paper = [t for t in both if PAPER_TABLE2[t][peer] > PAPER_TABLE2[t]["DISC"]]
        lines.append(f"- {peer} beats DISC on {len(here)} of {len(both)} task(s) here{_tasks(here)}, on "
                     f"{len(paper)} in the paper{_tasks(paper)}.")
    return "\n".join(lines)
