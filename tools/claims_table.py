"""The README's table of the paper's claims, from the committed studies: each verdict with its
p, its verdict after a Holm correction over every verdict of the table (one family), and
whether one job can flip it (leave-one-job-out stability, docs/study.md).

    .venv/bin/python tools/claims_table.py          # prints the table (README.md holds it)

tests/test_docs.py checks that README.md holds exactly what this prints.
"""

from __future__ import annotations

from pathlib import Path

from retain.experiments.report import CLAIM_KEYS
from retain.experiments.study import STUDY_SCALES
from retain.experiments.study_report import Verdict, verdict_family

ROOT = Path(__file__).resolve().parents[1]
#: The trials of a cell at the confirm scale; a verdict on more (an extended cell) says so.
SCALE_TRIALS = STUDY_SCALES["confirm"].trials
#: (column heading, study directory) in the README's order.
COLUMNS = (
    ("paper text", "studies/confirm-paper-default"),
    ("authors' noise", "studies/confirm-paper-noise"),
    ("400 updates", "studies/confirm-paper-updates-400"),
)
#: How each claim reads in the README.
STATEMENTS = {
    "FIFO degrades": "FIFO degrades on the task",
    "α=0.5 best": "α = 0.5 best on both measures",
    "α=1 trade-off": "α = 1 trades task for generalization",
    "KDE covers more": "KDE covers more than FIFO and TDE",
    "β=0.25 beats FIFO": "β = 0.25 beats FIFO on both measures",
    "TDE worse": "TDE is worse than FIFO",
}


def _p(p: float) -> str:
    return f"p < 1e{int(f'{p:.0e}'.split('e')[1]) + 1}" if p < 1e-4 else f"p = {p:.2g}"


def cell(verdict: Verdict) -> str:
    """E.g. '**yes** (p = 0.028); Holm: no (p = 0.34); *fragile*; 60 trials'."""
    claim = verdict.claim
    text = f"{'**yes**' if claim.supported else 'no'} ({_p(claim.p_value)})"
    text += f"; Holm: {'**yes**' if verdict.holds_after_holm else 'no'} ({_p(verdict.holm_p)})"
    text += "; *fragile*" if verdict.stability.fragile else ""
    return text + (f"; {verdict.trials} trials" if verdict.trials > SCALE_TRIALS else "")


def table() -> list[str]:
    """The Markdown lines of the table."""
    family = verdict_family([ROOT / d for _, d in COLUMNS])
    by = {(v.study.name, v.claim.key): v for v in family}
    lines = [
        "| claim | " + " | ".join(f"{h} ([study]({d}/study.md))" for h, d in COLUMNS) + " |",
        "| --- |" + " --- |" * len(COLUMNS),
    ]
    for key in CLAIM_KEYS:
        cells = [cell(by[(Path(d).name, key)]) for _, d in COLUMNS]
        lines.append(f"| {STATEMENTS[key]} | " + " | ".join(cells) + " |")
    fragile = sum(v.stability.fragile for v in family)
    lines += [
        "",
        f"{len(family)} tests: {len(CLAIM_KEYS)} claims × {len(COLUMNS)} variants, one family. "
        f"{sum(v.claim.supported for v in family)} verdicts are yes at p < 0.05 on their own, "
        f"{sum(v.holds_after_holm for v in family)} after a Holm correction over the "
        f"{len(family)}; {fragile} {'is' if fragile == 1 else 'are'} *fragile*: leaving out "
        "one job (a batch of trials) of a run it reads flips it.",
    ]
    return lines


if __name__ == "__main__":
    print("\n".join(table()))
