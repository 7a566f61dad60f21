"""tools/mutation.py's own arithmetic: the sample a pass runs and the interval docs/testing.md
quotes for it (the passes themselves take hours: `make mutation`)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

_SPEC = importlib.util.spec_from_file_location(
    "mutation_tool", Path(__file__).parents[1] / "tools" / "mutation.py"
)
mutation = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = mutation  # its dataclasses look their module up
_SPEC.loader.exec_module(mutation)


@pytest.mark.parametrize(("killed", "judged"), [(147, 150), (115, 144), (74, 90), (5, 5), (0, 7)])
def test_the_score_interval_is_wilsons_at_90_percent(killed, judged):
    want = stats.binomtest(killed, judged).proportion_ci(confidence_level=0.9, method="wilson")
    low, high = mutation.wilson_interval(killed, judged)
    assert low == pytest.approx(want.low, abs=1e-12) and high == pytest.approx(want.high, abs=1e-12)
    assert all(np.isnan(mutation.wilson_interval(0, 0)))


def test_a_sample_is_seeded_uniform_and_keeps_the_file_order():
    pending = [f"m.x_f__mutmut_{i}" for i in range(50)]
    first = mutation.sample_of(pending, 10, 0, "sac")
    assert len(first) == 10 and first == sorted(first, key=pending.index)
    assert first == mutation.sample_of(pending, 10, 0, "sac")  # the seed decides
    assert first != mutation.sample_of(pending, 10, 1, "sac")
    assert first != mutation.sample_of(pending, 10, 0, "training")  # and the group
    assert mutation.sample_of(pending, None, 0, "sac") == pending
    assert mutation.sample_of(pending, 80, 0, "sac") == pending
    # uniform: over many seeds every mutant is drawn about as often (10 of 50: p = 0.2)
    counts = np.zeros(len(pending))
    for seed in range(2000):
        for name in mutation.sample_of(pending, 10, seed, "sac"):
            counts[pending.index(name)] += 1
    assert stats.chisquare(counts, np.full(len(pending), 2000 * 0.2)).pvalue > 0.001
