"""Drive the engine with progress: :func:`run`.

:func:`run` calls the same compiled block function as :func:`~retain.engine.training.train`,
one block (``eval_every`` episodes of every trial) per call, so it can show progress; the
results are bit-identical to the pure, single-program ``train_trials``. Results directories are
written and read by :mod:`retain.engine.results`.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from retain._resources import require_fits, tree_bytes
from retain.engine.config import TrainConfig
from retain.engine.results import RunResult
from retain.engine.training import (
    Metrics,
    block,
    evaluate,
    init_trial,
    knobs,
    observer_names,
    structural,
    trial_keys,
)

__all__ = ["compiled", "estimate_bytes", "require_fits_in_memory", "run"]


def compiled(config: TrainConfig, vmapped: bool = True):
    """(init(keys, knobs), evaluate, block) for ``config``, jitted, over trials if ``vmapped``.

    Configs that differ only in traced values (α, β) share one compiled program.
    """
    return _compiled(structural(config), vmapped)


@functools.cache
def _compiled(config: TrainConfig, vmapped: bool):
    init = functools.partial(init_trial, config)
    ev = lambda trial: evaluate(config, trial.agent.actor)  # noqa: E731
    step = functools.partial(block, config)
    if vmapped:
        init, ev, step = jax.vmap(init, in_axes=(0, None)), jax.vmap(ev), jax.vmap(step)
    return jax.jit(init), jax.jit(ev), jax.jit(step, donate_argnums=0)


def estimate_bytes(config: TrainConfig, trials: int | None = None) -> int:
    """RAM that training ``trials`` trials of ``config`` at once needs: the trial states (networks,
    optimizers, every memory) and the metrics, computed from shapes without allocating."""
    trials = config.trials if trials is None else trials
    with jax.enable_x64(True):
        one = jax.eval_shape(
            functools.partial(init_trial, structural(config)), jax.random.key(0), knobs(config)
        )
    evaluations = config.episodes // config.eval_every + 1
    starts = 1 + len(config.params.generalization_starts)
    metrics = 4 * (config.episodes + 2 * evaluations * starts)
    return trials * (tree_bytes(one) + metrics)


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
) -> RunResult:
    """Train the trials of ``config`` with a progress bar; returns numpy metrics.

    ``trials=(i0, i1)`` trains only trials i0..i1-1 (with the keys they have in the full run),
    so a sweep can split a configuration into jobs. ``vmapped=False`` runs the trials one after
    the other (the per-trial loop the benchmark compares against).
    """
    i0, i1 = (0, config.trials) if trials is None else trials
    if not 0 <= i0 < i1 <= config.trials:
        raise ValueError(f"trials must be a range within [0, {config.trials}], got {trials}")
    require_fits_in_memory(config, (i1 - i0) if vmapped else 1)
    began = time.perf_counter()
    blocks = config.episodes // config.eval_every
    with jax.enable_x64(True):
        keys = trial_keys(config)[i0:i1]
        init, ev, step = compiled(config, vmapped)
        bar = tqdm(
            total=config.episodes * (i1 - i0),
            desc=f"train {config.memory} ({i1 - i0} trials)",
            unit="ep",
            disable=not progress,
            unit_scale=True,
        )
        batches = [keys] if vmapped else [keys[i : i + 1] for i in range(i1 - i0)]
        parts: list[Metrics] = []
        names = observer_names(config)
        passive: list[list[np.ndarray]] = [[] for _ in names]
        for batch_keys in batches:
            trial = (
                init(batch_keys, knobs(config)) if vmapped else init(batch_keys[0], knobs(config))
            )
            task0, general0, saturation0 = ev(trial)
            task, general, rewards, saturated = [task0], [general0], [], [saturation0]
            for _ in range(blocks):
                trial, (t, g, r, sat) = step(trial)
                task.append(t)
                general.append(g)
                rewards.append(r)
                saturated.append(sat)
                bar.update(config.eval_every * len(batch_keys))
                bar.set_postfix(task=f"{float(jnp.mean(t)):.2f}", gen=f"{float(jnp.mean(g)):.2f}")
            for i, mem in enumerate(trial.passive):
                states = np.asarray(mem.storage.state)
                sizes = np.atleast_1d(np.asarray(mem.size))
                states = states.reshape(-1, *states.shape[-2:])[:, : int(sizes.min())]
                passive[i].append(states)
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
    return RunResult(
        config=config,
        task=merged.task,
        generalization=merged.generalization,
        train_reward=merged.train_reward,
        saturation=merged.saturation,
        seconds=time.perf_counter() - began,
        first_trial=i0,
        passive={
            name: np.concatenate(parts_i, axis=0)
            for name, parts_i in zip(names, passive, strict=True)
        },
    )
