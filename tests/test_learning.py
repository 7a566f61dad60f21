"""Learning checks that fail when learning breaks: a short run of each agent with the 2016
paper's learner settings (DDPG and TD3 on the pendulum swing-up, SAC on gymnax's Pendulum-v1)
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
import pytest

from retain.engine.config import TrainConfig, paper_learner
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig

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


#: TD3 on the same config, measured for seeds 0-2 (AMD EPYC, AVX2), medians over the 5 trials:
#: learner -0.050, -0.052, -0.091; untrained -0.157 (every seed); no target networks -0.106,
#: -0.144, -0.144. Smallest margins: 0.066 over the untrained policy, 0.053 over no targets;
#: each required margin is under half of it.
TD3_MARGIN_OVER_UNTRAINED = 0.03
TD3_MARGIN_OVER_NO_TARGETS = 0.025

#: SAC with SB3's defaults learns nothing on the swing-up in 100 episodes (measured, seeds 0-2:
#: -0.157, the hanging still of the untrained mean action, learner and no targets alike): its
#: temperature starts at 1 against rewards of about 0.01 per step, so the entropy term rules.
#: Its check runs on gymnax's Pendulum-v1 instead (rewards up to about 16 per step), 5 trials x
#: 100 episodes of 200 steps; medians, seeds 0-3: learner -1.40, -1.22, -1.22, -1.32;
#: untrained -6.41; no targets -6.62, -6.22, -5.63, -4.89. Smallest margins 5.01 over the
#: untrained policy and 3.57 over no targets; each required margin is under half of it.
SAC_LEARNER = TrainConfig(
    agent="sac",
    task="gymnax/Pendulum-v1",
    trials=5,
    episodes=100,
    eval_every=100,
    steps=200,
    exploration=ExplorationConfig(),
    **paper_learner("sac"),
)
SAC_MARGIN_OVER_UNTRAINED = 2.0
SAC_MARGIN_OVER_NO_TARGETS = 1.5

#: Each agent's learning check: (config, margin over untrained, margin over no targets).
CHECKS = {
    "ddpg": (LEARNER, MARGIN_OVER_UNTRAINED, MARGIN_OVER_NO_TARGETS),
    "td3": (
        dataclasses.replace(LEARNER, agent="td3", **paper_learner("td3")),
        TD3_MARGIN_OVER_UNTRAINED,
        TD3_MARGIN_OVER_NO_TARGETS,
    ),
    "sac": (SAC_LEARNER, SAC_MARGIN_OVER_UNTRAINED, SAC_MARGIN_OVER_NO_TARGETS),
}


@pytest.mark.parametrize("agent", sorted(CHECKS))
def test_an_agent_beats_its_untrained_policy_and_the_variant_without_target_networks(agent):
    config, over_untrained, over_no_targets = CHECKS[agent]
    if config.task.startswith("gymnax/"):
        pytest.importorskip("gymnax", reason="this check runs on a gymnax task")
    untrained, learned = _median_scores(config)
    ((group, settings),) = paper_learner(config.agent).items()
    no_targets = dataclasses.replace(config, **{group: dataclasses.replace(settings, tau=1.0)})
    _, without_targets = _median_scores(no_targets)
    print(f"untrained {untrained:.3f}, learned {learned:.3f}, no targets {without_targets:.3f}")
    assert learned > untrained + over_untrained, (learned, untrained)
    assert learned > without_targets + over_no_targets, (learned, without_targets)
