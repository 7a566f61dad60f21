"""Learning checks that fail when learning breaks: a short DDPG run on the pendulum swing-up
must beat its own untrained policy and the same run without target networks (τ = 1, the
target equal to the online network after every step) by stated margins.

The reference test (test_ddpg_reference.py) pins one update to float32 rounding; this checks
that the updates, put together by the engine, learn. A target update that follows the online
networks (τ·target + (1-τ)·online), a critic target without the reward, an actor that climbs
the wrong way, a memory that returns stale batches: each leaves the policy near the untrained
one or near the no-target variant.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from retain.agents.ddpg import DDPGConfig
from retain.engine.config import TrainConfig
from retain.engine.driver import run

# 5 trials x 100 episodes of 200 steps, the library's DDPG defaults, FIFO: ~15 s a run here.
LEARNER = TrainConfig(task="pendulum", trials=5, episodes=100, eval_every=100, steps=200)

#: Measured on this config, medians over the 5 trials of the final noise-free score per step,
#: for seeds 0-3 (AVX-512 machine): learner -0.035 to -0.039; untrained -0.157 (every seed);
#: no target networks -0.144 (every seed: 4 or 5 of 5 trials stay at the bottom). Margins over
#: the untrained policy 0.118-0.122 and over no targets 0.105-0.109, so each required margin is
#: under half of the smallest one seen. Means instead of medians gave margins of 0.033-0.109,
#: because a trial either swings up (about -0.035) or stays down (-0.144).
MARGIN_OVER_UNTRAINED = 0.05
MARGIN_OVER_NO_TARGETS = 0.05


def _median_scores(config: TrainConfig) -> tuple[float, float]:
    """(untrained, final): medians over trials of the task score at the first and the last
    evaluation (the first precedes any update)."""
    task = run(config, progress=False).task
    return float(np.median(task[:, 0])), float(np.median(task[:, -1]))


def test_ddpg_beats_its_untrained_policy_and_the_variant_without_target_networks():
    untrained, learned = _median_scores(LEARNER)
    no_targets = dataclasses.replace(LEARNER, ddpg=DDPGConfig(tau=1.0))
    _, without_targets = _median_scores(no_targets)
    print(f"untrained {untrained:.3f}, learned {learned:.3f}, no targets {without_targets:.3f}")
    assert learned > untrained + MARGIN_OVER_UNTRAINED, (learned, untrained)
    assert learned > without_targets + MARGIN_OVER_NO_TARGETS, (learned, without_targets)
