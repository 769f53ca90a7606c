"""A task's claim (the paper's Table 1: DISC against PPO) and its verdict from our seeds, said with the numbers.

The rule, the same for every task: the paper's DISC is *above* PPO where its lead exceeds its DISC's
sample std across seeds, *level* otherwise; ours are above, level or below by the same yardstick
(the paper's std, our seeds' spread being unmeasured with one seed). The verdict is

- *reproduced*: the same relation, and our DISC's max average return at or above the paper's less two
  of its standard deviations;
- *direction only*: the same relation, our DISC's figure below that;
- *not reproduced*: another relation;
- *not measured*: no DISC or no PPO row pooled runs with the paper's settings at its budget.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from discrl.analysis.runs import PAPER_TABLE1
from discrl.training.envs import PAPER_TASKS

__all__ = ["Verdict", "paper_claim", "verdict", "relation", "RULE"]

RULE = ("The paper's DISC is *above* PPO where its lead exceeds its DISC's sample std across seeds, *level with* it "
        "otherwise; ours are above, level with or below PPO by the same yardstick (the paper's std: with one seed our "
        "spread is not measured). **Reproduced**: the same relation, and our DISC's max average return at or above "
        "the paper's less two of its stds; **direction only**: the same relation, our DISC's figure below that; **not "
        "reproduced**: another relation; **not measured**: no DISC or no PPO row of the paper's settings reached the "
        "budget. Only runs of the paper's settings that reached the budget are pooled (a row's seeds); a run stopped "
        "short is a row of its own, with its steps.")

WORDS = {"above": "above", "level": "level with", "below": "below"}
SPREADS = 2.0  # our DISC's figure counts as the paper's down to this many of the paper's sample stds below it


@dataclass(frozen=True)
class Verdict:
    """A task's verdict (``reproduced``, ``direction only``, ``not reproduced``, ``not measured``) and why."""

    task: str
    verdict: str
    because: str


def _paper(task: str) -> tuple[float, float, float]:
    """The paper's DISC figure, its sample std and the paper's PPO figure for ``task``."""
    disc, std = (float(v) for v in PAPER_TABLE1[task]["DISC"].split("±"))
    return disc, std, float(PAPER_TABLE1[task]["PPO"])


def relation(gap: float, yardstick: float) -> str:
    """``above``, ``level`` or ``below``: DISC less PPO against the yardstick (the paper's DISC std)."""
    return "above" if gap > yardstick else "below" if gap < -yardstick else "level"


def paper_claim(task: str) -> str:
    """The paper's claim for ``task``, with its numbers: ``DISC 5469.04 ± 283.62 against PPO 1628.96 ...``."""
    disc, std, ppo = _paper(task)
    return (f"DISC {WORDS[relation(disc - ppo, std)]} PPO: max average return DISC {PAPER_TABLE1[task]['DISC']} "
            f"against PPO {PAPER_TABLE1[task]['PPO']} over {PAPER_TASKS[task]:,} steps (Table 1, 5 seeds, the "
            "task's v1).")


def _seeds(row: Mapping) -> str:
    interval = "one seed, no interval" if row["seeds"] < 2 else \
        f"{row['seeds']} seeds, ± {row['std']:.1f}, 95% interval [{row['low']:.1f}, {row['high']:.1f}]"
    start = f"; at evaluation {row['evaluation']}, {row['at_step']:,.0f} steps: the start" \
        if row["max_at_start"] else ""
    return f"{row['max_average_return']:.1f} ({interval}{start})"


def verdict(task: str, rows: Mapping[str, Mapping]) -> Verdict:
    """The verdict of ``task`` from its main rows by label (``rows["DISC"]``, ``rows["PPO"]``: report rows of
    runs with the paper's settings at its budget); see the module docstring for the rule."""
    disc_row, ppo_row = rows.get("DISC"), rows.get("PPO")
    if task not in PAPER_TABLE1:
        return Verdict(task, "not measured", "the paper's Table 1 has no figure for this task")
    if disc_row is None or ppo_row is None:
        missing = " and ".join(a for a, r in (("DISC", disc_row), ("PPO", ppo_row)) if r is None)
        return Verdict(task, "not measured", f"no {missing} run with the paper's settings reached the "
                                             f"{PAPER_TASKS[task]:,}-step budget")
    disc, std, ppo = _paper(task)
    ours, theirs = disc_row["max_average_return"], ppo_row["max_average_return"]
    claimed, found = relation(disc - ppo, std), relation(ours - theirs, std)
    floor = disc - SPREADS * std
    reaches = ours >= floor
    outcome = "not reproduced" if found != claimed else "reproduced" if reaches else "direction only"
    because = (f"DISC {_seeds(disc_row)} against PPO {_seeds(ppo_row)}: DISC {WORDS[found]} PPO (a difference of "
               f"{ours - theirs:+.1f} against the paper's DISC std {std:.1f}; the paper: {claimed}, "
               f"{disc - ppo:+.1f}); DISC's figure {'at or above' if reaches else 'below'} the paper's "
               f"{disc:.1f} less two stds, {floor:.1f}")
    if disc_row["seeds"] < 2 or ppo_row["seeds"] < 2:
        because += "; fewer than two seeds, so our spread is not measured"
    return Verdict(task, outcome, because + ".")
