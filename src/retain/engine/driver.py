"""Drive the engine with progress: :func:`run`.

:func:`run` trains the episodes of :func:`~retain.engine.training.train` from Python, one
compiled stage of an episode at a time (act, remember, update; an evaluation after every
``eval_every`` episodes), so it can show progress and so that configurations share the stages
they have in common (the rollout of a task, the updates of a memory layout): a study's
variants compile a fraction of what whole programs would. The results are bit-identical to
the pure, single-program ``train_trials`` (tested, with every config field changed). Results
directories are written and read by :mod:`retain.engine.results`.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from retain._resources import require_fits, tree_bytes
from retain.agents.protocol import Agent
from retain.engine.checkpoint import CHECKPOINT_SECONDS, Checkpoint
from retain.engine.config import TrainConfig
from retain.engine.programs import compiler_options, program_keys, stage_inputs, structural
from retain.engine.results import RunResult, join_named
from retain.engine.training import (
    Metrics,
    TrialState,
    act,
    assemble_trial,
    episode_of,
    evaluate,
    evaluation_episodes,
    first_learning_update,
    init_trial,
    knobs,
    observer_names,
    remember,
    setup,
    split_trial_key,
    task_dims,
    trial_keys,
    update,
    updates_write_memories,
)
from retain.envs.task import score_unit
from retain.memory.diagnostics import kernel_health

__all__ = [
    "clear_compiled",
    "compiled",
    "estimate_bytes",
    "fusable",
    "relative_cost",
    "require_fits_in_memory",
    "run",
    "run_fused",
]


def compiled(config: TrainConfig, vmapped: bool = True, lane_knobs: bool = False):
    """(init(keys, knobs), evaluate(trial), block(trial)) for ``config``, over trials if
    ``vmapped``: block runs training.block one compiled stage at a time.

    Configs that differ only in traced values (α, β) share one compiled program. With
    ``lane_knobs`` the knobs carry the trials axis too (one α/β per trial: fused configs).
    """
    return _compiled(structural(config), vmapped, lane_knobs)


#: Compiled programs kept: each holds native code (and memory mappings, of which Linux allows a
#: process ~65,000), so a long sweep in one process must not keep every program it compiled.
COMPILED_KEPT = 8


@functools.lru_cache(maxsize=COMPILED_KEPT)
def _compiled(config: TrainConfig, vmapped: bool, lane_knobs: bool = False):
    keys = program_keys(config)
    agent = _compiled_agent_init(*keys["init"], vmapped)
    learner = setup(config).agent
    init_inputs = jax.tree_util.tree_map(
        lambda b: np.float32(b), learner.init_inputs(*task_dims(config))
    )
    assemble = _compiled_assemble(keys["assemble"], vmapped, lane_knobs)
    split = _compiled_split(vmapped)
    acting, remembering, updating, evaluating = (
        _compiled_stage(name, keys[name], vmapped)
        for name in ("act", "remember", "update", "evaluate")
    )
    # this config's values in the programs that take them as inputs (keyed without them)
    # numpy scalars: converted at each call, in x64 mode
    acting, remembering, evaluating = (
        functools.partial(stage, stage_inputs(config, name))
        for name, stage in (("act", acting), ("remember", remembering), ("evaluate", evaluating))
    )

    def init(keys: jax.Array, knob) -> TrialState:
        """training.init_trial, in three compiled parts: the networks' part (several seconds
        of compiling, for its many random draws) is shared by every config with these DDPG
        settings and dimensions. Same bits as one program (tested)."""
        k_agent, k_run = split(keys)
        return assemble(agent(k_agent, init_inputs), k_run, knob)

    def evaluate_trial(trial: TrialState) -> tuple:
        """The evaluation of ``trial``'s agent (training.evaluate)."""
        return evaluating(learner.acting(trial.agent))

    per_episode = config.updates_per_episode
    first_learning = first_learning_update(
        config.steps, per_episode, config.learner_settings.learning_starts
    )

    def step(trial: TrialState) -> tuple[TrialState, Metrics]:
        """training.block, one stage program at a time (same bits as one program, tested). An
        episode wholly within the agent's warm-up runs no update program: the single program
        computes its updates and keeps none of them."""
        rewards = []
        first = int(np.asarray(trial.episode).reshape(-1)[0])  # every trial's
        for i in range(config.eval_every):
            warming = (first + i + 1) * per_episode <= first_learning  # no update learns
            episode = np.int32(first + i)
            update = _warming_up if warming else _with_episode(updating, episode)
            trial, reward = episode_of(trial, acting, remembering, update, learner.acting)
            rewards.append(reward)
        task, general, saturated = evaluate_trial(trial)
        return trial, Metrics(task, general, jnp.stack(rewards, axis=-1), saturated)

    return init, evaluate_trial, step


def _with_episode(updating: Callable, episode: np.int32) -> Callable:
    """The compiled update stage given the episode count as one scalar, for all trials (the
    stage takes it unbatched), in place of the trial state's per-trial copy."""
    return lambda agent, memories, knob, _, key: updating(agent, memories, knob, episode, key)


def _warming_up(agent: Any, memories: Any, knob: Any, episode: jax.Array, key: jax.Array) -> tuple:
    """The update stage of an episode wholly within the warm-up: no update (what the update
    program would keep of its own), the episode counted."""
    return agent, None, episode + 1


#: Which arguments each stage's program may overwrite in place: the memories it writes and the
#: networks it updates (counted after the inputs, see :data:`_TAKE_INPUTS`).
_DONATED = {"act": (), "remember": (1, 2), "update": (0, 1), "evaluate": ()}
#: The stages whose programs take the config's :class:`~retain.engine.training.StageInputs`
#: as their first argument (the same for every trial).
_TAKE_INPUTS = frozenset({"act", "remember", "evaluate"})
_STAGES = {"act": act, "remember": remember, "update": update}
#: The stages compiled as a one-step loop body (see :func:`_loop_body`): the updates. The others
#: give the single program's bits on their own, and in place (the memories' writes).
_LOOP_BODIES = frozenset({"update"})


@functools.lru_cache(maxsize=4 * COMPILED_KEPT)
def _compiled_stage(name: str, config: TrainConfig, vmapped: bool) -> Callable:
    """One stage of :func:`training.episode` (or the evaluation) for ``config``, jitted (the
    update as a one-step loop body, see :func:`_loop_body`), over trials if ``vmapped``. The
    stages of :data:`_TAKE_INPUTS` take the config's stage inputs first, shared by the trials."""
    if name == "evaluate":
        stage = functools.partial(evaluate, config)
    elif name in _LOOP_BODIES:
        stage = _loop_body(functools.partial(_STAGES[name], config))
    else:
        stage = functools.partial(_STAGES[name], config)
    donated = _DONATED[name]
    if name == "update" and not updates_write_memories(config):
        donated = (0,)  # the memories are only read: they stay the caller's
    options = compiler_options(name, config)
    if name not in _TAKE_INPUTS:
        # the update stage takes the episode count unbatched (the same in every trial), so the
        # updates' indices are too and an agent's cond on them stays a branch
        axes = (0, 0, 0, None, 0) if name == "update" else 0
        return jax.jit(
            jax.vmap(stage, in_axes=axes) if vmapped else stage,
            donate_argnums=donated,
            compiler_options=options,
        )

    def taking_inputs(inputs, *args):
        if not vmapped:
            return stage(*args, inputs)
        return jax.vmap(lambda *trial: stage(*trial, inputs))(*args)

    taking_inputs.__name__ = name  # the name JAX logs and caches the program under
    return jax.jit(
        taking_inputs, donate_argnums=tuple(i + 1 for i in donated), compiler_options=options
    )


def _loop_body(stage: Callable) -> Callable:
    """``stage`` run as the body of a one-step ``lax.scan``. XLA then compiles it as it does
    inside the single program's episode loop, with the same bits; compiled on its own, it may
    round a few network weights differently (measured)."""

    def looped(*args):
        _, out = jax.lax.scan(lambda carry, _: (carry, stage(*carry)), args, None, length=1)
        return jax.tree_util.tree_map(lambda x: x[0], out)

    return looped


@functools.lru_cache(maxsize=COMPILED_KEPT)
def _compiled_assemble(config: TrainConfig, vmapped: bool, lane_knobs: bool) -> Callable:
    """training.assemble_trial for ``config``, jitted, over trials if ``vmapped``."""
    assemble = functools.partial(assemble_trial, config)
    if vmapped:
        assemble = jax.vmap(assemble, in_axes=(0, 0, 0 if lane_knobs else None))
    return jax.jit(assemble)


@functools.cache
def _compiled_split(vmapped: bool) -> Callable:
    """training.split_trial_key, jitted, over trials if ``vmapped`` (the same for every config)."""
    return jax.jit(jax.vmap(split_trial_key) if vmapped else split_trial_key)


@functools.lru_cache(maxsize=COMPILED_KEPT)
def _compiled_agent_init(agent: Agent, state_dim: int, action_dim: int, vmapped: bool):
    """init_trial's ``agent.init`` call, for every config with this agent (its init's fields)
    and these dimensions (see :func:`~retain.engine.training.task_dims`): (keys, inputs) ->
    agent states, the agent's :meth:`~retain.agents.protocol.Agent.init_inputs` (DDPG: the
    layers' bounds) given as float32 inputs."""

    def init(key: jax.Array, inputs):
        return agent.init(key, state_dim, action_dim, inputs)

    # It runs once per run, and compiling it takes seconds (its threefry draws): LLVM's
    # optimization level 1 halves that, with the same bits (tested against init_trial).
    return jax.jit(
        jax.vmap(init, in_axes=(0, None)) if vmapped else init,
        compiler_options={"xla_backend_optimization_level": 1},
    )


def clear_compiled() -> None:
    """Free every compiled program this process holds: the engine's, the environments' and
    JAX's own caches (the next call compiles again). Long-running processes that train many
    different configurations can call it between them."""
    from retain.envs import env, vector

    _compiled.cache_clear()
    _compiled_stage.cache_clear()
    _compiled_assemble.cache_clear()
    _compiled_split.cache_clear()
    _compiled_agent_init.cache_clear()
    for cached in (
        vector._compiled_step,
        vector._compiled_episodic,
        env.float64_transition,
        env._compiled_episodic,
    ):
        cached.cache_clear()
    jax.clear_caches()


def estimate_bytes(config: TrainConfig, trials: int | None = None) -> int:
    """RAM that training ``trials`` trials of ``config`` at once needs: the trial states (networks,
    optimizers, every memory) and the metrics, computed from shapes without allocating."""
    trials = config.trials if trials is None else trials
    with jax.enable_x64(True):
        one = jax.eval_shape(
            functools.partial(init_trial, structural(config)), jax.random.key(0), knobs(config)
        )
    evaluations = config.episodes // config.eval_every + 1
    starts = evaluation_episodes(config.params)
    metrics = 4 * (config.episodes + 2 * evaluations * starts)
    return trials * (tree_bytes(one) + metrics)


def relative_cost(config: TrainConfig) -> float:
    """Estimated compute of one trial of ``config``, in arbitrary units, for scheduling (not
    a time): per episode, the updates' batch rows plus the KDE inserts (O(capacity) each) plus
    the passive TDE refresh (O(capacity)); docs/performance.md compares it with measured job
    times."""
    layout = config.layout
    per_episode = config.updates_per_episode * config.learner_settings.batch_size
    for spec in (*layout.memories, *layout.observers):
        per_episode += config.steps * spec.retention.insert_cost(spec.capacity)
    for spec in layout.observers:
        if spec.uses_td_errors:
            per_episode += spec.capacity / 5
    return float(config.episodes * per_episode)


def require_fits_in_memory(config: TrainConfig, trials: int | None = None) -> None:
    """MemoryError with the estimate if training these trials at once would not fit in RAM."""
    trials = config.trials if trials is None else trials
    require_fits(
        f"training {trials} trials of memory={config.memory!r} "
        f"(capacities {[m.capacity for m in config.layout.memories]})",
        estimate_bytes(config, trials),
    )


def run(
    config: TrainConfig,
    progress: bool = True,
    vmapped: bool = True,
    trials: tuple[int, int] | None = None,
    report: Callable[[int], None] | None = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_seconds: float = CHECKPOINT_SECONDS,
) -> RunResult:
    """Train the trials of ``config`` with a progress bar; returns numpy metrics.

    ``trials=(i0, i1)`` trains only trials i0..i1-1 (with the keys they have in the full run),
    so a sweep can split a configuration into jobs. ``vmapped=False`` runs the trials one after
    the other (the per-trial loop the benchmark compares against). ``report(n)`` is called
    after each block with the trial-episodes it trained (a worker's progress, for its driver).

    ``checkpoint``: a directory where the run's state is written after a block of episodes
    once ``checkpoint_seconds`` have passed since the last write (:mod:`.checkpoint`); a run
    started with a checkpoint of the same config and trials there resumes from it, bit for
    bit. The caller removes it once the results are kept. Vmapped trials only.
    """
    if checkpoint is not None and not vmapped:
        raise ValueError("checkpoint needs vmapped trials (vmapped=True)")
    saving = None if checkpoint is None else (checkpoint, checkpoint_seconds)
    return _run_lanes([config], progress, vmapped, trials, False, report, saving)[0]


def fusable(a: TrainConfig, b: TrainConfig) -> bool:
    """Whether ``a`` and ``b`` differ only in traced values (α, β): one compiled program can
    train both at once (:func:`run_fused`)."""
    return structural(a) == structural(b)


def run_fused(
    configs: list[TrainConfig] | tuple[TrainConfig, ...],
    progress: bool = True,
    trials: tuple[int, int] | None = None,
) -> list[RunResult]:
    """Train several configs that differ only in traced values (α, β; see :func:`fusable`) as
    one vmapped program over all their trials, each trial with its config's knobs; returns one
    result per config, in order. Each config's trials use the keys they have in :func:`run`,
    so results equal running them apart (bit for bit on this machine; tested). Each result's
    ``seconds`` is the fused program's wall time divided by the number of configs.
    """
    configs = list(configs)
    if not configs:
        raise ValueError("run_fused needs at least one config")
    for other in configs[1:]:
        if not fusable(configs[0], other):
            raise ValueError(
                "run_fused needs configs that differ only in traced values (alpha, beta); "
                f"{configs[0].memory!r} and {other.memory!r} differ in structure"
            )
    return _run_lanes(configs, progress, True, trials, fused=True)


def _run_lanes(
    configs: list[TrainConfig],
    progress: bool,
    vmapped: bool,
    trials: tuple[int, int] | None,
    fused: bool,
    report: Callable[[int], None] | None = None,
    saving: tuple[str | os.PathLike, float] | None = None,
) -> list[RunResult]:
    config = configs[0]
    i0, i1 = (0, config.trials) if trials is None else trials
    checkpoint = None if saving is None else Checkpoint(saving[0], config, (i0, i1))
    if not 0 <= i0 < i1 <= config.trials:
        raise ValueError(f"trials must be a range within [0, {config.trials}], got {trials}")
    per_config = i1 - i0
    require_fits_in_memory(config, per_config * len(configs) if vmapped else 1)
    began = time.perf_counter()
    blocks = config.episodes // config.eval_every
    factor = score_unit(config.params, config.steps)[1]  # the bar shows the task's unit
    digits = 2 if factor == 1.0 else 1
    with jax.enable_x64(True):
        keys = jnp.concatenate([trial_keys(c)[i0:i1] for c in configs])
        init, ev, step = compiled(config, vmapped, lane_knobs=fused)
        shared = knobs(config)
        names = config.label("+".join(sorted({c.memory for c in configs})))
        bar = tqdm(
            total=config.episodes * len(keys),
            desc=f"train {names} ({len(keys)} trials)",
            unit="trial-ep",
            disable=not progress,
            unit_scale=True,
        )
        if fused:  # each trial carries its own config's knobs
            lane = jax.tree_util.tree_map(
                lambda *values: jnp.repeat(jnp.stack(values), per_config, axis=0),
                *(knobs(c) for c in configs),
            )
            batches = [(keys, lane)]
        elif vmapped:
            batches = [(keys, shared)]
        else:
            batches = [(keys[i], shared) for i in range(len(keys))]
        parts: list[Metrics] = []
        observers = observer_names(config)
        passive: list[list[np.ndarray]] = [[] for _ in observers]
        kernels: list[dict[str, np.ndarray]] = []
        fills: list[dict[str, np.ndarray]] = []
        for batch_keys, batch_knobs in batches:
            trial = init(batch_keys, batch_knobs)
            held = None if checkpoint is None else checkpoint.read(trial)
            per_block = config.eval_every * (len(batch_keys) if vmapped else 1)
            if held is None:
                task0, general0, saturation0 = ev(trial)
                task, general, rewards, saturated = [task0], [general0], [], [saturation0]
                first = 0
            else:  # a checkpoint of this run: its state and the metrics of its blocks
                trial, first, kept = held
                task, general = kept["task"], kept["generalization"]
                rewards, saturated = kept["train_reward"], kept["saturation"]
                bar.write(f"resuming from {checkpoint.path}: {first} of {blocks} blocks done")
                bar.update(first * per_block)
            saved = time.perf_counter()
            for block in range(first, blocks):
                trial, (t, g, r, sat) = step(trial)
                task.append(t)
                general.append(g)
                rewards.append(r)
                saturated.append(sat)
                bar.update(per_block)
                if report is not None:
                    report(per_block)
                bar.set_postfix(
                    task=f"{factor * float(jnp.mean(t)):.{digits}f}",
                    gen=f"{factor * float(jnp.mean(g)):.{digits}f}",
                )
                due = time.perf_counter() - saved >= saving[1] if saving else False
                if due and block + 1 < blocks:
                    kept = {"task": task, "generalization": general}
                    kept.update(train_reward=rewards, saturation=saturated)
                    checkpoint.write(trial, block + 1, kept)
                    saved = time.perf_counter()
            for i, mem in enumerate(trial.passive):
                states = np.asarray(mem.storage.state)
                sizes = np.atleast_1d(np.asarray(mem.size))
                states = states.reshape(-1, *states.shape[-2:])[:, : int(sizes.min())]
                passive[i].append(states)
            kernels.append(kernel_health_of(config, trial, vmapped))
            fills.append(fill_of(config, trial))
            stack = lambda xs: np.atleast_2d(np.stack([np.asarray(x) for x in xs], axis=-1))  # noqa: E731
            parts.append(
                Metrics(
                    task=stack(task),
                    generalization=stack(general),
                    train_reward=np.atleast_2d(
                        np.concatenate([np.asarray(r) for r in rewards], axis=-1)
                    ),
                    saturation=stack(saturated),
                )
            )
        bar.close()
    merged = Metrics(*(np.concatenate(fields, axis=0) for fields in zip(*parts, strict=True)))
    held = {name: np.concatenate(p, axis=0) for name, p in zip(observers, passive, strict=True)}
    kernel, filled = join_named(kernels), join_named(fills)
    seconds = (time.perf_counter() - began) / len(configs)
    results = []
    for k, c in enumerate(configs):
        rows = slice(k * per_config, (k + 1) * per_config)
        results.append(
            RunResult(
                config=c,
                task=merged.task[rows],
                generalization=merged.generalization[rows],
                train_reward=merged.train_reward[rows],
                saturation=merged.saturation[rows],
                seconds=seconds,
                first_trial=i0,
                passive={name: states[rows] for name, states in held.items()},
                kernel={name: health[rows] for name, health in kernel.items()},
                filled={name: share[rows] for name, share in filled.items()},
            )
        )
    return results


def memory_names(config: TrainConfig) -> list[str]:
    """The names results give the memories ``config`` learns from, in layout order:
    "memory-I-RETENTION" ("memory-1-kde": the layout's second memory, a KDE)."""
    return [f"memory-{i}-{spec.retention.name}" for i, spec in enumerate(config.layout.memories)]


def fill_of(config: TrainConfig, trial: TrialState) -> dict[str, np.ndarray]:
    """The share of its slots each memory ``config`` learns from holds at the end of
    ``trial`` (one trial or a vmapped batch), by :func:`memory_names`: (trials,) float64."""
    return {
        name: np.atleast_1d(np.asarray(mem.size, np.float64)) / spec.capacity
        for name, spec, mem in zip(
            memory_names(config), config.layout.memories, trial.memories, strict=True
        )
    }


def kernel_health_of(
    config: TrainConfig, trial: TrialState, vmapped: bool
) -> dict[str, np.ndarray]:
    """The :class:`~retain.memory.diagnostics.KernelHealth` of every memory of ``trial`` whose
    retention keeps eq. 7's densities (KDE, RunningKDE), learning ones ("memory-1-kde": the
    second memory of the layout) and passive ones ("passive-kde"), as (trials, 3) float64
    arrays of (neighbours, isolated, C); NaN for a trial whose memory is empty. ``trial`` holds
    a batch of trials if ``vmapped``, else one."""
    layout = config.layout
    memories = [
        (name, spec.retention, mem)
        for name, spec, mem in zip(
            memory_names(config), layout.memories, trial.memories, strict=True
        )
    ]
    memories += [
        (f"passive-{spec.retention.name}", spec.retention, mem)
        for spec, mem in zip(layout.observers, trial.passive, strict=True)
    ]
    found = {}
    with jax.enable_x64(True):
        for name, retention, mem in memories:
            densities = (jax.vmap(retention.densities) if vmapped else retention.densities)(mem)
            if densities is None:  # a policy without densities
                continue
            values = np.atleast_2d(np.asarray(densities))
            sizes = np.atleast_1d(np.asarray(mem.size))
            held = (jax.vmap(retention.kernel_constant) if vmapped else retention.kernel_constant)(
                mem
            )
            constants = np.broadcast_to(
                np.nan if held is None else np.asarray(held, np.float64), sizes.shape
            )
            found[name] = np.array(
                [
                    tuple(kernel_health(row[:size], C)) if size else (np.nan, np.nan, C)
                    for row, size, C in zip(values, sizes, constants, strict=True)
                ],
                np.float64,
            ).reshape(-1, 3)
    return found
