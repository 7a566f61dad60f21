"""Shared test helpers: a count of the fuzz cases each bad-input test tried, printed at the end."""

from __future__ import annotations

from collections import Counter

FUZZ_CASES: Counter[str] = Counter()


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if FUZZ_CASES:
        total = sum(FUZZ_CASES.values())
        terminalreporter.section(f"bad-input fuzz cases tried: {total}")
        for target, count in sorted(FUZZ_CASES.items()):
            terminalreporter.write_line(f"{count:6d}  {target}")
