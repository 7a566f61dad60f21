"""How far a verdict can be trusted: Holm's correction against its definition, trials left
out of a result, and leave-one-job-out stability against verdicts decided by hand."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from retain.engine import TrainConfig
from retain.engine.results import RunResult
from retain.experiments import stats
from retain.experiments.report import claims
from retain.experiments.robustness import (
    Stability,
    holm,
    holm_distinct,
    leave_one_job_out,
    without_trials,
)


def test_holm_adjusts_each_p_by_its_rank_and_keeps_the_order_given():
    # sorted: 0.01 x 4 = 0.04; 0.03 x 3 = 0.09; 0.04 x 2 = 0.08 -> 0.09 (monotone); 0.2 x 1
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.2]), [0.04, 0.09, 0.09, 0.2])
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])  # capped at 1
    np.testing.assert_allclose(holm([np.nan, 0.01]), [1.0, 0.02])  # NaN never rejects
    assert holm([]).shape == (0,)
    with pytest.raises(ValueError, match="flat sequence"):
        holm(np.zeros((2, 2)))


def test_holm_counts_a_test_read_by_several_verdicts_once():
    # ("a" twice is one test): the family is a, b, c, so 0.01 x 3, 0.04 x 1 -> 0.04, 0.02 x 2
    keys, p = ["a", "b", "a", "c"], [0.01, 0.04, 0.01, 0.02]
    np.testing.assert_allclose(holm_distinct(keys, p), [0.03, 0.04, 0.03, 0.04])
    np.testing.assert_allclose(holm_distinct(["a", "b"], [0.01, 0.04]), holm([0.01, 0.04]))
    assert holm_distinct([], []).shape == (0,)
    with pytest.raises(ValueError, match="2 keys for 1 p-values"):
        holm_distinct(["a", "b"], [0.1])
    assert Stability(0, 0).describe() == "untested (each run it reads is one job)"
    assert Stability(3, 2).describe() == "fragile (2 of 3 resamples keep it)"


def _result(finals: list[float], trials_config: TrainConfig) -> RunResult:
    """A run whose every evaluation of trial i scores finals[i] (so its final is finals[i])."""
    task = np.repeat(np.asarray(finals, np.float32)[:, None], 11, axis=1)
    return RunResult(
        config=trials_config,
        task=task,
        generalization=task.copy(),
        train_reward=np.zeros((len(finals), 20), np.float32),
        seconds=0.0,
        passive={"kde": np.arange(len(finals) * 2, dtype=np.float32).reshape(-1, 1, 2)},
    )


CONFIG = TrainConfig(trials=6, episodes=20, eval_every=2)


def test_trials_left_out_leave_every_other_row_as_it_was():
    result = _result([0.0, 1.0, 2.0, 3.0, 4.0, 5.0], CONFIG)
    held = without_trials(result, 2, 4)
    np.testing.assert_array_equal(held.task[:, 0], [0.0, 1.0, 4.0, 5.0])
    np.testing.assert_array_equal(held.passive["kde"][:, 0, 0], [0.0, 2.0, 8.0, 10.0])
    assert held.config == result.config and result.task.shape[0] == 6  # the input unchanged
    with pytest.raises(ValueError, match="not within"):
        without_trials(result, 4, 7)


def test_a_verdict_that_rests_on_one_job_is_fragile():
    """TDE worse than FIFO holds over both TDE jobs only because of its second: leaving that
    one out flips it. Each of the four resamples (2 runs x 2 jobs) is decided here by hand."""
    fifo = [1.0, 1.1, 0.9, 1.05, 0.95, 1.0]
    tde = [1.0, 1.1, 0.9, 0.0, 0.1, -0.1]
    results = {"fifo": _result(fifo, CONFIG), "tde": _result(tde, CONFIG)}
    jobs = {"fifo": [(0, 3), (3, 6)], "tde": [(0, 3), (3, 6)]}

    def worse(a: list[float], b: list[float]) -> bool:
        return stats.greater(np.array(a), np.array(b), ("FIFO", "TDE"), "task").supported()

    assert worse(fifo, tde)  # the stored verdict: yes
    by_hand = [
        worse(fifo[3:], tde),
        worse(fifo[:3], tde),
        worse(fifo, tde[3:]),
        worse(fifo, tde[:3]),
    ]
    assert by_hand[3] is False  # without TDE's second job it does not hold
    found = leave_one_job_out(results, jobs, claims)
    assert found["TDE worse"] == Stability(4, sum(by_hand))
    assert found["TDE worse"].fragile and "fragile" in found["TDE worse"].describe()
    # a run of a single job is never left out; a claim none of whose runs is resampled is stable
    alone = leave_one_job_out(results, {"fifo": [(0, 6)], "tde": [(0, 6)]}, claims)
    assert alone["TDE worse"] == Stability(0, 0) and not alone["TDE worse"].fragile


def test_a_verdict_far_from_its_threshold_is_stable():
    far = {
        "fifo": _result([1.0, 1.1, 0.9, 1.05, 0.95, 1.0], CONFIG),
        "tde": _result([0.0, 0.1, -0.1, 0.05, -0.05, 0.0], CONFIG),
    }
    found = leave_one_job_out(far, {"fifo": [(0, 3), (3, 6)], "tde": [(0, 3), (3, 6)]}, claims)
    assert found["TDE worse"] == Stability(4, 4) and found["TDE worse"].share == 1.0
    assert dataclasses.replace(found["TDE worse"], kept=3).share == 0.75
