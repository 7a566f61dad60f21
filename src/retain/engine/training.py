"""The training engine: ``train(config, key)`` runs one whole trial as a pure function.

Read top to bottom, one trial is:

    init:     networks, empty memories
    evaluate  (noise-free, task start and generalization starts)
    repeat episodes // eval_every times:                       <- one "block"
        repeat eval_every times:                               <- one episode
            rollout 200 steps with OU noise scaled by ε_k      (lax.scan)
            [hypothetical: replace experiences with prob. α]
            write the episode into every memory, in order      (lax.scan inside core.add)
            100 updates: sample, agent step, TD errors back    (lax.scan)
        evaluate

The agent (DDPG by default; TD3, SAC) is a :class:`~retain.agents.protocol.Agent`: the engine
calls its methods and carries its state, and owns the exploration noise of deterministic ones
(:mod:`retain.engine.exploration`).

``train`` is ``vmap``ped over trials, so all trials of a configuration are one compiled
program. An episode is three stages (:func:`act`, :func:`remember`, :func:`update`), each a
pure function of only what it reads; :func:`~retain.engine.driver.run` compiles each alone
and calls them from Python, to show progress and to share them between configurations (which
share what :mod:`retain.engine.programs` decides); both give bit-identical results.
Everything runs in JAX's x64 mode so that KDE densities are float64; networks, physics and
stored experiences are float32.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from retain.agents.protocol import Agent, Transitions
from retain.engine.config import TrainConfig
from retain.engine.exploration import Schedule, scheduled_scale
from retain.envs.task import (
    EVALUATION_RESETS,
    EVALUATION_SEEDS,
    ControlTask,
    EpisodicTask,
    has_model,
    simulator,
    with_task_inputs,
)
from retain.memory import core
from retain.memory.layout import Knobs, MemoryLayout
from retain.memory.sampling import (
    Batch,
    gather_mixture,
    plan_episode,
    plan_without_replacement,
    sample_mixture,
)
from retain.memory.storage import MemoryState

Array = jax.Array
F32 = jnp.float32

__all__ = [
    "Acted",
    "Metrics",
    "Setup",
    "StageInputs",
    "TrialState",
    "act",
    "assemble_trial",
    "block",
    "episode",
    "episode_of",
    "evaluate",
    "evaluation_episodes",
    "init_trial",
    "knobs",
    "learn",
    "observer_names",
    "policy",
    "remember",
    "rollout",
    "runs_own_task",
    "saturation",
    "saturation_states",
    "setup",
    "split_trial_key",
    "task_dims",
    "train",
    "train_trials",
    "trial_keys",
    "update",
    "updates_write_memories",
]


def knobs(config: TrainConfig) -> Knobs:
    """The traced values of ``config``: those of its memory layout (see
    :meth:`~retain.memory.layout.MemoryLayout.knobs`)."""
    return config.layout.knobs()


class TrialState(NamedTuple):
    """Everything one trial carries from one episode to the next."""

    agent: Any  # the agent's state (a pytree; DDPG: an AgentState)
    memories: tuple[MemoryState, ...]
    episode: Array  # int32 (), episodes done
    key: Array
    knobs: Knobs
    noise: Array  # float32 (A,), the exploration noise at the end of the last episode
    passive: tuple[MemoryState, ...] = ()  # Fig. 4's observers, see observer_names


class Metrics(NamedTuple):
    """Per-trial results, all in eq. 10 reward per step whatever the learner's reward.
    task, generalization: (evaluations,) of noise-free episodes; train_reward: (episodes,) of
    training episodes; saturation: (evaluations,) fraction of the actor's outputs over a 20x20
    state grid (400 fixed random states if S > 2) whose pre-tanh value exceeds 3 in magnitude,
    NaN for agents without one (SAC)."""

    task: Array
    generalization: Array
    train_reward: Array
    saturation: Array


# --------------------------------------------------------------------------- set-up


class Setup(NamedTuple):
    """Static pieces derived from a config (hashable: closed over by the compiled functions)."""

    params: ControlTask
    layout: MemoryLayout
    agent: Agent


@functools.cache
def setup(config: TrainConfig) -> Setup:
    """The simulator, the memory layout and the agent that ``config`` describes."""
    return Setup(config.params, config.layout, config.learner)


class StageInputs(NamedTuple):
    """Values of a config that the compiled rollout, writes and evaluation take as inputs
    rather than build in (:func:`retain.engine.programs.stage_inputs`): configs that differ
    only in them share those programs, with the same bits as building them in (tested)."""

    task: dict[str, Array]  # the task's constants (Magman: coils, rail ends, reward)
    schedule: Schedule  # the exploration schedule ε_k


def _task(config: TrainConfig, inputs: StageInputs | None) -> ControlTask:
    """The task a stage computes with: ``config``'s, with ``inputs`` (if given) in place of
    the constants they hold."""
    params = setup(config).params
    return params if inputs is None else with_task_inputs(params, inputs.task)


def observer_names(config: TrainConfig) -> tuple[str, ...]:
    """Names of the passive memories (Fig. 4's observers), in the order of
    ``TrialState.passive``: their retention policies' names, e.g. ("fifo", "tde", "kde")."""
    return tuple(spec.retention.name for spec in config.layout.observers)


def init_trial(config: TrainConfig, key: Array, knob: Knobs | None = None) -> TrialState:
    """A fresh trial: new networks, empty memories; ``knob`` defaults to ``knobs(config)``."""
    k_agent, k_run = split_trial_key(key)
    agent = setup(config).agent
    dims = task_dims(config)
    return assemble_trial(config, agent.init(k_agent, *dims, agent.init_inputs(*dims)), k_run, knob)


def split_trial_key(key: Array) -> tuple[Array, Array]:
    """A trial key's two halves: (the networks' init key, the run key)."""
    k_agent, k_run = jax.random.split(key)
    return k_agent, k_run


def task_dims(config: TrainConfig) -> tuple[int, int]:
    """(S, A): the task's state and action dimensions. The networks' init reads only these and
    the agent, so the driver compiles it once for every config that shares them."""
    params = setup(config).params
    return params.state_box.dim, params.action_box.dim


def assemble_trial(
    config: TrainConfig, agent: Any, key: Array, knob: Knobs | None = None
) -> TrialState:
    """A fresh trial around the fresh networks ``agent``: empty memories, the run key ``key``
    (the second half of :func:`split_trial_key`), ``knob`` (default ``knobs(config)``)."""
    layout = setup(config).layout
    s, a = task_dims(config)
    memories = tuple(core.init(m.retention, m.capacity, s, a) for m in layout.memories)
    passive = tuple(core.init(m.retention, m.capacity, s, a) for m in layout.observers)
    knob = knobs(config) if knob is None else knob
    noise = jnp.zeros((a,), F32)
    return TrialState(agent, memories, jnp.asarray(0, jnp.int32), key, knob, noise, passive)


# ------------------------------------------------------------------------ episodes


def policy(agent: Agent, params: ControlTask, actor: Any, state: Array) -> Array:
    """Noise-free actions (Magman: currents [A]) of ``agent`` with acting parameters ``actor``
    (:meth:`~retain.agents.protocol.Agent.acting`) for physical states. (..., S) -> (..., A)."""
    return params.action_box.denormalize(
        agent.policy(actor, params.state_box.normalize(jnp.asarray(state)))
    )


#: Saturation is measured at the centres of a SATURATION_GRID x SATURATION_GRID grid over the
#: normalized state box.
SATURATION_GRID = 20
#: A pre-tanh actor output beyond this magnitude counts as saturated (tanh(3) = 0.995).
SATURATION_THRESHOLD = 3.0


def saturation_states(state_dim: int) -> Array:
    """The normalized states saturation is measured at: the centres of a SATURATION_GRID^S
    grid for S <= 2, else SATURATION_GRID² states drawn once, uniformly, from a fixed key (a
    grid would grow as 20^S). (N, S)."""
    if state_dim > 2:
        return jax.random.uniform(
            jax.random.key(0), (SATURATION_GRID**2, state_dim), F32, -1.0, 1.0
        )
    centres = (jnp.arange(SATURATION_GRID, dtype=F32) + 0.5) / SATURATION_GRID * 2.0 - 1.0
    axes = jnp.meshgrid(*[centres] * state_dim, indexing="ij")
    return jnp.stack(axes, axis=-1).reshape(-1, state_dim)


def saturation(agent: Agent, actor: Any, state_dim: int = 2) -> Array:
    """Fraction of ``agent``'s actor outputs (states x action dims) with |pre-tanh| > 3 over
    :func:`saturation_states`; NaN for an agent without a pre-tanh output. Scalar."""
    pre = agent.preactivation(actor, saturation_states(state_dim))
    if pre is None:
        return jnp.asarray(jnp.nan, F32)
    return jnp.mean((jnp.abs(pre) > SATURATION_THRESHOLD).astype(F32))


def evaluate(
    config: TrainConfig, actor: Any, inputs: StageInputs | None = None
) -> tuple[Array, Array, Array]:
    """(task, generalization, saturation): the task's score per step (Magman: eq. 10 reward)
    of noise-free episodes from the task start and averaged over the generalization starts,
    and :func:`saturation`. Scalars. ``inputs``
    (:func:`~retain.engine.programs.stage_inputs`) replace the config's own values, if given."""
    params = _task(config, inputs)
    agent = setup(config).agent
    if not has_model(params):
        task, general = (
            _evaluate_resets(config, params, agent, actor, seed, n)
            for seed, n in zip(EVALUATION_SEEDS, EVALUATION_RESETS, strict=True)
        )
        return task, general, saturation(agent, actor, params.state_box.dim)
    starts = jnp.asarray((params.task_start, *params.generalization_starts), F32)

    def step(states: Array, _: None) -> tuple[Array, Array]:
        actions = policy(agent, params, actor, states)
        next_states, _ = params.transition(states, actions)
        return next_states, params.score(states, actions, next_states)

    _, rewards = jax.lax.scan(step, starts, None, length=config.steps)  # (steps, starts)
    per_start = jnp.mean(rewards, axis=0)
    return per_start[0], jnp.mean(per_start[1:]), saturation(agent, actor, params.state_box.dim)


def _evaluate_resets(
    config: TrainConfig, params: EpisodicTask, agent: Agent, actor: Any, seed: int, n: int
) -> Array:
    """Mean over the resets of ``n`` keys from ``seed`` of the noise-free episode's reward per
    step: its return over ``config.steps`` steps, the steps after it ends counting 0. Scalar."""

    def one(key: Array) -> Array:
        k_reset, k_steps = jax.random.split(key)
        env_state, obs = params.reset(k_reset)

        def step(carry: tuple, k: Array) -> tuple[tuple, Array]:
            env_state, obs, running = carry
            action = policy(agent, params, actor, obs)
            env_state, obs, reward, terminated, truncated = params.step(k, env_state, action)
            scored = jnp.where(running, reward, 0.0)
            running = running & ~(terminated | truncated)
            return (env_state, obs, running), scored

        start = (env_state, obs, jnp.asarray(True))
        _, rewards = jax.lax.scan(step, start, jax.random.split(k_steps, config.steps))
        return jnp.sum(rewards) / config.steps

    return jnp.mean(jax.vmap(one)(jax.random.split(jax.random.key(seed), n))).astype(F32)


def evaluation_episodes(params: ControlTask | EpisodicTask) -> int:
    """Episodes of one evaluation: the task start and the generalization starts, or the
    held-out resets (:data:`~retain.envs.task.EVALUATION_RESETS`)."""
    if has_model(params):
        return 1 + len(params.generalization_starts)
    return sum(EVALUATION_RESETS)


def rollout(
    config: TrainConfig, trial: TrialState, key: Array
) -> tuple[core.Experience, Array, Array]:
    """One training episode from the task start, exploring at scale ε_k.

    Returns the episode's experiences in physical units (fields with a leading axis of
    ``steps``, rewards as the learner sees them), the mean eq. 10 reward per step, and the
    noise at the episode's end (A,).
    """
    return _rollout(
        config, setup(config).agent.acting(trial.agent), trial.episode, trial.noise, key
    )


def _rollout(
    config: TrainConfig,
    actor: Any,
    episode: Array,
    noise: Array,
    key: Array,
    inputs: StageInputs | None = None,
) -> tuple[core.Experience, Array, Array]:
    params = _task(config, inputs)
    if inputs is None:
        epsilon = config.exploration.scale(episode)
    else:
        epsilon = scheduled_scale(inputs.schedule, episode)
    if not has_model(params):
        return _episodic_rollout(config, params, actor, epsilon, noise, key, episode)
    keys = jax.random.split(key, config.steps)

    def step(carry: tuple[Array, Array], xs: tuple) -> tuple[tuple[Array, Array], tuple]:
        state, noise = carry
        k, t = xs
        action, greedy, noise = _exploring(
            config, actor, state, noise, epsilon, k, params, episode, t
        )
        current = params.action_box.denormalize(action)
        next_state, reward = params.transition(state, current)
        performance = params.score(state, current, next_state)
        explored = jnp.mean(jnp.abs(action - greedy))  # ‖a - μ(s)‖₁ / A, network units
        return (next_state, noise), (state, current, reward, next_state, performance, explored)

    start = (jnp.asarray(params.task_start, F32), config.exploration.start(noise))
    (_, noise), (states, currents, rewards, next_states, performance, explored) = jax.lax.scan(
        step, start, (keys, _step_indices(config))
    )
    episode = core.as_experience(states, currents, rewards, next_states, False, explored)
    return episode, jnp.mean(performance), noise


def _exploring(
    config: TrainConfig,
    actor: Any,
    state: Array,
    noise: Array,
    epsilon: Array,
    key: Array,
    params: ControlTask | EpisodicTask,
    episode: Array,
    t: Array | None,
) -> tuple[Array, Array, Array]:
    """(exploring action, greedy action (both normalized, (A,)), next noise) at the physical
    state or observation ``state``, step ``t`` of episode ``episode``: the engine's noise
    process scaled by ε_k for a deterministic agent, the agent's own sampling at scale ε_k
    otherwise, and within the warm-up a uniform action (``t`` None: a deterministic agent
    without one, :func:`_step_indices`)."""
    agent = setup(config).agent
    obs = params.state_box.normalize(state)
    greedy = agent.policy(actor, obs)
    if agent.deterministic:
        noise = config.exploration.step(noise, key)
        explored = (jnp.clip(greedy + epsilon * noise, -1.0, 1.0), greedy, noise)
    else:
        explored = (agent.explore(actor, obs, key, epsilon, t), greedy, noise)
    if config.learner_settings.learning_starts == 0:
        return explored
    return _warming_up(config, explored, episode, t, key)


def _step_indices(config: TrainConfig) -> Array | None:
    """Steps 0..T-1 of an episode, scanned beside the rollout's keys where the agent has a
    warm-up or samples its own exploring actions (:meth:`Agent.explore` reads the step), (T,);
    None otherwise, so that a deterministic agent's rollout without one is the program it
    was."""
    if config.learner_settings.learning_starts == 0 and setup(config).agent.deterministic:
        return None
    return jnp.arange(config.steps, dtype=jnp.int32)


def _warming_up(
    config: TrainConfig, explored: tuple[Array, Array, Array], episode: Array, t: Array, key: Array
) -> tuple[Array, Array, Array]:
    """:func:`_exploring`'s result, its action replaced by a uniformly random one in [-1, 1]
    while the trial's environment step episode·steps + t is within the agent's warm-up
    (``learning_starts``)."""
    action, greedy, noise = explored
    uniform = jax.random.uniform(jax.random.fold_in(key, 1), action.shape, F32, -1.0, 1.0)
    warm = episode * config.steps + t < config.learner_settings.learning_starts
    return jnp.where(warm, uniform, action), greedy, noise


def _episodic_rollout(
    config: TrainConfig,
    params: EpisodicTask,
    actor: Any,
    epsilon: Array,
    noise: Array,
    key: Array,
    episode: Array,
) -> tuple[core.Experience, Array, Array]:
    """:func:`rollout` of an episodic task: ``config.steps`` steps from a reset, the task
    reset again whenever it terminates or truncates within them (the engine's episode ends in
    a truncation of its own). Experiences keep the true next observation and the task's
    termination; the reward per step is the task's reward."""
    k_start, k_steps = jax.random.split(key)
    env_state, obs = params.reset(k_start)

    def step(carry: tuple, xs: tuple) -> tuple[tuple, tuple]:
        env_state, obs, noise = carry
        k, t = xs
        k_act, k_env, k_reset = jax.random.split(k, 3)
        action, greedy, noise = _exploring(
            config, actor, obs, noise, epsilon, k_act, params, episode, t
        )
        physical = params.action_box.denormalize(action)
        stepped, next_obs, reward, terminated, truncated = params.step(k_env, env_state, physical)
        reset_state, reset_obs = params.reset(k_reset)
        ended = jnp.logical_or(terminated, truncated)
        env_state = jax.tree_util.tree_map(
            lambda fresh, old: jnp.where(ended, fresh, old), reset_state, stepped
        )
        carried = jnp.where(ended, reset_obs, next_obs)
        explored = jnp.mean(jnp.abs(action - greedy))
        return (env_state, carried, noise), (obs, physical, reward, next_obs, terminated, explored)

    start = (env_state, obs, config.exploration.start(noise))
    keys = jax.random.split(k_steps, config.steps)
    (_, _, noise), (obs, actions, rewards, next_obs, terminated, explored) = jax.lax.scan(
        step, start, (keys, _step_indices(config))
    )
    episode = core.as_experience(obs, actions, rewards, next_obs, terminated, explored)
    return episode, jnp.mean(rewards).astype(F32), noise


def normalized(
    params: ControlTask, e: core.Experience | Batch
) -> tuple[Array, Array, Array, Array, Array]:
    """(state, action, reward, next_state, terminated) as the networks see them: states and
    actions mapped to [-1, 1]. Shapes as in ``e``."""
    return (
        params.state_box.normalize(jnp.asarray(e.state)),
        params.action_box.normalize(jnp.asarray(e.action)),
        e.reward,
        params.state_box.normalize(jnp.asarray(e.next_state)),
        e.terminated,
    )


def learn(config: TrainConfig, trial: TrialState, key: Array) -> TrialState:
    """The updates after an episode: sample, normalize, agent step, TD errors (and replay
    counts, for samplers that read them) back."""
    agent, memories = _learn(config, trial.agent, trial.memories, trial.knobs, trial.episode, key)
    return trial._replace(agent=agent, memories=memories)


def _learn(
    config: TrainConfig,
    agent: Any,
    memories: tuple[MemoryState, ...],
    knob: Knobs,
    episode: Array,
    key: Array,
) -> tuple[Any, tuple[MemoryState, ...]]:
    s = setup(config)
    probabilities = s.layout.probabilities(episode, knob)
    samplers = tuple(m.sampler for m in s.layout.memories)
    updates, batch_size = config.updates_per_episode, config.learner_settings.batch_size
    warmup = config.learner_settings.learning_starts
    progress = episode.astype(F32) / max(config.episodes - 1, 1)  # 0 first, 1 last
    drawn_each_update = config.replacement and not s.layout.plans_episodes
    if drawn_each_update:
        draws = jax.random.split(key, updates)
    elif config.replacement:  # e.g. rank-based PER: ranked once, stratified over the episode
        draws = plan_episode(memories, samplers, probabilities, key, updates, batch_size, progress)
    else:  # the episode's batches planned at once, memories fixed during the updates
        draws = plan_without_replacement(memories, probabilities, key, updates, batch_size)

    def one(carry: tuple[Any, tuple], xs: tuple) -> tuple[tuple, None]:
        agent, memories = carry
        draw, index = xs
        if drawn_each_update:
            batch = sample_mixture(memories, samplers, probabilities, draw, batch_size, progress)
        elif config.replacement:
            source, indices, weights = draw
            batch = gather_mixture(memories, source, indices)._replace(weights=weights)
        else:
            batch = gather_mixture(memories, *draw)
        transitions = Transitions(*normalized(s.params, batch))
        agent, td_error, _ = s.agent.update(agent, transitions, batch.weights, index)
        if s.layout.uses_td_errors:
            memories = core.route_td_errors(memories, batch.source, batch.indices, td_error)
        if s.layout.counts_replays:
            memories = core.count_replays(memories, batch.source, batch.indices)
        return (agent, memories), None

    # each update's index among the trial's learning updates (0: the first after the warm-up),
    # from the episode count and the scan's own counter: the same in every trial, so not
    # batched under vmap (the driver passes the episode unbatched) and an agent may branch on it
    first = first_learning_update(config.steps, updates, warmup)
    indices = episode.astype(jnp.int32) * updates + jnp.arange(updates, dtype=jnp.int32) - first
    if warmup == 0:
        (agent, memories), _ = jax.lax.scan(one, (agent, memories), (draws, indices))
        return agent, memories

    def after_warmup(carry: tuple[Any, tuple], xs: tuple) -> tuple[tuple, None]:
        # an update before the warm-up's end (a negative index) is skipped; its draw is made,
        # so the keys stay the same
        stepped, _ = one(carry, xs)
        learning = xs[1] >= 0
        kept = jax.tree_util.tree_map(lambda n, o: jnp.where(learning, n, o), stepped, carry)
        return kept, None

    (agent, memories), _ = jax.lax.scan(after_warmup, (agent, memories), (draws, indices))
    return agent, memories


def first_learning_update(steps: int, updates: int, warmup: int) -> int:
    """The index, counted over the whole trial (episode · ``updates`` + i), of its first update
    after a warm-up of ``warmup`` environment steps, with ``updates`` updates per episode of
    ``steps`` steps: update i of an episode stands for environment step episode · steps +
    (i + 1) · steps / updates, and learns once that step is past the warm-up (without one,
    every update learns)."""
    if warmup == 0:  # every update learns
        return 0
    episode = warmup // steps
    while True:  # the warm-up ends in this episode or at the start of the next
        for i in range(updates):
            if episode * steps + ((i + 1) * steps) // updates > warmup:
                return episode * updates + i
        episode += 1


def _refresh_td_errors(
    config: TrainConfig, agent: Any, passive: tuple[MemoryState, ...]
) -> tuple[MemoryState, ...]:
    """The passive memories, those whose retention reads |TD errors| (TDE) with them recomputed
    for all their contents by the current networks (they are never replayed, so nothing else
    would update them)."""
    s = setup(config)
    refreshed = []
    for spec, mem in zip(s.layout.observers, passive, strict=True):
        if spec.uses_td_errors:
            errors = s.agent.td_errors(agent, Transitions(*normalized(s.params, mem.storage)))
            filled = jnp.arange(mem.capacity) < mem.size
            # empty slots keep 0; the fill phase never consults the errors anyway
            mem = mem._replace(td_error=jnp.where(filled, jnp.abs(errors), 0.0).astype(F32))
        refreshed.append(mem)
    return tuple(refreshed)


# The episode in three stages, each a pure function of only what it reads. ``episode``
# composes them into one program; the driver compiles each alone, so configurations that
# differ elsewhere share it (the rollout does not depend on the memories, the updates not on
# the physics' constants).


class Acted(NamedTuple):
    """What :func:`act` returns: the trial's next key, the episode's experiences, its mean eq.
    10 reward per step, the noise at its end, and the keys of the stages that follow."""

    key: Array
    experiences: core.Experience
    train_reward: Array
    noise: Array
    k_writer: Array
    k_memories: Array
    k_learn: Array


def act(
    config: TrainConfig,
    actor: Any,
    episode: Array,
    noise: Array,
    key: Array,
    inputs: StageInputs | None = None,
) -> Acted:
    """Stage 1 of an episode: split the trial key, roll out one exploring episode with the
    agent's acting parameters ``actor``. Reads ``config``'s task, agent, steps and exploration
    only; ``inputs`` (:func:`~retain.engine.programs.stage_inputs`) replace its task constants
    and schedule, if given."""
    key, k_roll, k_hyp, k_mem, k_learn = jax.random.split(key, 5)
    experiences, train_reward, noise = _rollout(config, actor, episode, noise, k_roll, inputs)
    return Acted(key, experiences, train_reward, noise, k_hyp, k_mem, k_learn)


def remember(
    config: TrainConfig,
    agent: Any,
    memories: tuple[MemoryState, ...],
    passive: tuple[MemoryState, ...],
    knob: Knobs,
    experiences: core.Experience,
    k_writer: Array,
    k_memories: Array,
    inputs: StageInputs | None = None,
) -> tuple[tuple[MemoryState, ...], tuple[MemoryState, ...]]:
    """Stage 2: the layout's writer (e.g. hypothetical experiences), then the episode written
    into every memory in order, and into the passive ones (TDE's errors refreshed first).
    ``inputs`` (:func:`~retain.engine.programs.stage_inputs`) replace the task's constants in a
    writer that runs the config's own task, if given."""
    s = setup(config)
    layout = s.layout
    if layout.writer is not None:
        actor = s.agent.acting(agent)
        writer = layout.writer
        if inputs is not None and runs_own_task(config):
            writer = dataclasses.replace(writer, simulate=_task(config, inputs).transition)
        experiences, _ = writer(
            k_writer,
            experiences,
            alpha=knob.alpha,
            policy=lambda x: policy(s.agent, s.params, actor, x),
        )
    memories = tuple(
        core.refresh(
            spec.retention,
            core.add(spec.retention, m, experiences, jax.random.fold_in(k_memories, i))[0],
        )  # refresh: once per episode (e.g. Expl's re-ranking); a no-op for most policies
        for i, (spec, m) in enumerate(zip(layout.memories, memories, strict=True))
    )
    observed = _refresh_td_errors(config, agent, passive)
    passive = tuple(
        core.refresh(
            spec.retention,
            core.add(spec.retention, m, experiences, jax.random.fold_in(k_memories, 100 + i))[0],
        )
        for i, (spec, m) in enumerate(zip(layout.observers, observed, strict=True))
    )
    return memories, passive


def runs_own_task(config: TrainConfig) -> bool:
    """Whether ``config``'s writer simulates ``config``'s own task (e.g. the hypothetical
    preset's), rather than a simulator of its user's."""
    writer, params = setup(config).layout.writer, setup(config).params
    return has_model(params) and getattr(writer, "simulate", None) == simulator(params)


def update(
    config: TrainConfig,
    agent: Any,
    memories: tuple[MemoryState, ...],
    knob: Knobs,
    episode: Array,
    k_learn: Array,
) -> tuple[Any, tuple[MemoryState, ...] | None, Array]:
    """Stage 3: the episode's updates (:func:`learn`). Returns (agent, memories, episodes done
    after it); memories is None when the updates do not write to them (no |TD errors| or
    replay counts to keep), so a compiled stage need not pass them through."""
    agent, memories = _learn(config, agent, memories, knob, episode, k_learn)
    return agent, memories if updates_write_memories(config) else None, episode + 1


def updates_write_memories(config: TrainConfig) -> bool:
    """Whether :func:`update` writes to the memories (|TD errors| back, replay counts)."""
    layout = setup(config).layout
    return layout.uses_td_errors or layout.counts_replays


def episode(config: TrainConfig, trial: TrialState) -> tuple[TrialState, Array]:
    """One whole episode: rollout, memory writes, updates. Returns (trial, mean reward/step)."""
    stages = (functools.partial(f, config) for f in (act, remember, update))
    return episode_of(trial, *stages, setup(config).agent.acting)


def episode_of(
    trial: TrialState, act: Callable, remember: Callable, update: Callable, acting: Callable
) -> tuple[TrialState, Array]:
    """One episode from the three stages, given as functions without the config (e.g. the
    driver's compiled ones), and the agent's :meth:`~retain.agents.protocol.Agent.acting`.
    Returns (trial, mean reward/step)."""
    acted = act(acting(trial.agent), trial.episode, trial.noise, trial.key)
    memories, passive = remember(
        trial.agent,
        trial.memories,
        trial.passive,
        trial.knobs,
        acted.experiences,
        acted.k_writer,
        acted.k_memories,
    )
    agent, updated, done = update(trial.agent, memories, trial.knobs, trial.episode, acted.k_learn)
    memories = memories if updated is None else updated
    trial = trial._replace(
        agent=agent, memories=memories, passive=passive, key=acted.key, noise=acted.noise
    )
    return trial._replace(episode=done), acted.train_reward


def block(config: TrainConfig, trial: TrialState) -> tuple[TrialState, Metrics]:
    """``eval_every`` episodes, then an evaluation. Returns (trial, Metrics of one evaluation:
    task (), generalization (), train_reward (eval_every,), saturation ())."""
    trial, rewards = jax.lax.scan(
        lambda t, _: episode(config, t), trial, None, length=config.eval_every
    )
    task, general, saturated = evaluate(config, setup(config).agent.acting(trial.agent))
    return trial, Metrics(task, general, rewards, saturated)


# ------------------------------------------------------------------------ pure API


def train(config: TrainConfig, key: Array) -> Metrics:
    """One whole trial as a pure function of (config, key). Call inside ``jax.enable_x64``."""
    trial = init_trial(config, key)
    first = evaluate(config, setup(config).agent.acting(trial.agent))
    _, m = jax.lax.scan(
        lambda t, _: block(config, t), trial, None, length=config.episodes // config.eval_every
    )
    task0, general0, saturation0 = first
    return Metrics(
        task=jnp.concatenate([task0[None], m.task]),
        generalization=jnp.concatenate([general0[None], m.generalization]),
        train_reward=m.train_reward.reshape(-1),
        saturation=jnp.concatenate([saturation0[None], m.saturation]),
    )


def trial_keys(config: TrainConfig) -> Array:
    """One key per trial, derived from ``config.seed``: shape (trials,)."""
    return jax.random.split(jax.random.key(config.seed), config.trials)


def train_trials(config: TrainConfig) -> Metrics:
    """All trials of ``config``, vmapped, as one compiled program. Fields gain a trials axis."""
    with jax.enable_x64(True):
        return jax.jit(jax.vmap(functools.partial(train, config)))(trial_keys(config))
