"""``DIR/benchmark.md``: every cell of a benchmark on one normalized scale, aggregated as the
rliable recommendations say (Agarwal et al., NeurIPS 2021), and the paper's two directions
decided per task × agent cell.

* **Normalized score** per task: 0 = a uniformly random policy (actions drawn uniformly from
  the action box, the same starts or held-out resets as the evaluations), 1 = the reference:
  the near-optimal planner (:mod:`retain.envs.planner`) where the task has a model, else the
  best final score any trial of any cell reached on that task (labelled "best seen"). Task
  performance and generalization each have their own 0 and 1.
* **Final** score of a trial: the mean of its last 10% of evaluations.
* **Collapse**: a trial whose final normalized task score is below its own best window of the
  same length by more than :data:`COLLAPSE_MARGIN` (a quarter of the random-to-reference gap).
* **Aggregates** over tasks, per agent × regime × memory: the interquartile mean (IQM) of the
  trials' normalized final scores with a stratified-bootstrap 95% interval (trials resampled
  within each task); the probability of improvement over FIFO, P(X > FIFO) averaged over tasks
  (ties count one half) with its stratified-bootstrap 95% interval; performance profiles (the
  share of runs scoring above τ).
* **The paper's two directions** (task performance after exploration decays; generalization),
  each decided on every task × agent cell of the ``decay`` regime by a two-sided Welch t-test
  of FIFO + KDE (β = 0.25) against FIFO, Holm-corrected over that direction's cells at a
  family-wise α = 0.05: better, worse, or not distinguishable.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as scipy_stats

from retain.engine.config import TrainConfig
from retain.engine.results import RunResult
from retain.envs.task import EVALUATION_RESETS, EVALUATION_SEEDS, has_model, score_unit
from retain.experiments import robustness, stats
from retain.experiments.benchmark import (
    BASELINE,
    LEARNERS,
    PAPER_METHOD,
    BenchmarkScale,
    Cell,
    cell_seconds,
    cells,
    compile_seconds,
    jobs_of,
    memory_label,
    memory_shares,
    program_of,
    stored_benchmark,
)
from retain.experiments.cost import DEFAULT_COST_MODEL, read_cost_model
from retain.experiments.optimal import cached_reference
from retain.experiments.report import kernel_cells
from retain.experiments.sweep import collect
from retain.intervals import mean_ci
from retain.memory.diagnostics import DEGENERATE_MASS, KernelHealth
from retain.persist import read_checked, write_atomic, write_json

__all__ = [
    "COLLAPSE_MARGIN",
    "Scores",
    "decide_direction",
    "holm",
    "random_policy_scores",
    "render_benchmark",
    "scores",
]

#: A trial collapses when its final normalized task score is below its best window by more.
COLLAPSE_MARGIN = 0.25
#: Family-wise level of every decision.
ALPHA = 0.05
#: The learners' check: the normalized final task score FIFO must reach under persistent
#: exploration, by task, before a memory conclusion is drawn from a cell (the bar the
#: benchmark's issue set full-strength learners on the pendulum tasks).
LEARNER_BAR: dict[str, float] = {"pendulum": 0.7, "gymnax/Pendulum-v1": 0.7}
#: The regime and memory of the learners' check.
CHECK_REGIME, CHECK_MEMORY = "persistent", BASELINE
METRICS = ("task", "generalization")
RANDOM_FORMAT = "retain.random-policy"
RANDOM_VERSION = 1
#: Random-policy episodes per start (model tasks) or per held-out reset (episodic tasks).
RANDOM_REPEATS = 16


# --------------------------------------------------------------------- the zero of each task


def random_policy_scores(config: TrainConfig, seed: int = 0) -> tuple[float, float]:
    """(task, generalization) score per step of a uniformly random policy on ``config``'s
    task, measured as the engine evaluates a learned one: model tasks from the task start and
    averaged over the generalization starts; episodic tasks over the held-out resets of the
    evaluations (the steps after an episode ends count 0). :data:`RANDOM_REPEATS` episodes per
    start or reset, ``config.steps`` steps each."""
    params = config.params
    low = jnp.asarray(params.action_box.low, jnp.float32)
    high = jnp.asarray(params.action_box.high, jnp.float32)
    key = jax.random.key(seed)

    def uniform(k: jax.Array) -> jax.Array:
        return jax.random.uniform(k, low.shape, jnp.float32, low, high)

    if has_model(params):
        starts = jnp.asarray((params.task_start, *params.generalization_starts), jnp.float32)

        def episode(start: jax.Array, k: jax.Array) -> jax.Array:
            def step(s: jax.Array, kk: jax.Array) -> tuple[jax.Array, jax.Array]:
                a = uniform(kk)
                s2, _ = params.transition(s, a)
                return s2, params.score(s, a, s2)

            _, rewards = jax.lax.scan(step, start, jax.random.split(k, config.steps))
            return jnp.mean(rewards)

        keys = jax.random.split(key, (starts.shape[0], RANDOM_REPEATS))
        per_start = jax.jit(jax.vmap(lambda s, ks: jax.vmap(lambda k: episode(s, k))(ks)))(
            starts, keys
        ).mean(axis=1)
        per_start = np.asarray(per_start, np.float64)
        return float(per_start[0]), float(per_start[1:].mean())

    def resets(reset_seed: int, n: int) -> float:
        def one(k_reset: jax.Array, k_act: jax.Array) -> jax.Array:
            env_state, _ = params.reset(k_reset)

            def step(carry: tuple, k: jax.Array) -> tuple[tuple, jax.Array]:
                env_state, running = carry
                k_env, k_a = jax.random.split(k)
                env_state, _, reward, terminated, truncated = params.step(
                    k_env, env_state, uniform(k_a)
                )
                scored = jnp.where(running, reward, 0.0)
                return (env_state, running & ~(terminated | truncated)), scored

            start = (env_state, jnp.asarray(True))
            _, rewards = jax.lax.scan(step, start, jax.random.split(k_act, config.steps))
            return jnp.sum(rewards) / config.steps

        reset_keys = jax.random.split(jax.random.key(reset_seed), n)
        act_keys = jax.random.split(jax.random.fold_in(key, reset_seed), (n, RANDOM_REPEATS))
        values = jax.jit(jax.vmap(lambda kr, ka: jax.vmap(lambda k: one(kr, k))(ka)))(
            reset_keys, act_keys
        )
        return float(np.mean(np.asarray(values, np.float64)))

    task_seed, general_seed = EVALUATION_SEEDS
    task_n, general_n = EVALUATION_RESETS
    return resets(task_seed, task_n), resets(general_seed, general_n)


def _random_key(config: TrainConfig, seed: int) -> str:
    return json.dumps(
        {"task": config.task, "params": repr(config.params), "steps": config.steps, "seed": seed},
        sort_keys=True,
    )


def cached_random_scores(config: TrainConfig, out: str | os.PathLike, seed: int = 0) -> tuple:
    """:func:`random_policy_scores`, kept in ``out/reference/random-<digest>.json``."""
    key = _random_key(config, seed)
    path = Path(out) / "reference" / f"random-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"
    try:
        held = read_checked(path, RANDOM_FORMAT, RANDOM_VERSION, "random-policy scores")
        if held.get("key") == key:
            return float(held["task"]), float(held["generalization"])
    except (ValueError, TypeError, KeyError):
        pass  # absent or damaged: measure again
    task, general = random_policy_scores(config, seed)
    record = {"format": RANDOM_FORMAT, "version": RANDOM_VERSION, "key": key}
    write_json(path, {**record, "task": task, "generalization": general})
    return task, general


# ------------------------------------------------------------------------------- the scores


@dataclasses.dataclass(frozen=True)
class Scores:
    """Every cell's trials on the normalized scale, and what the scale is made of."""

    cells: list[Cell]
    final: dict[tuple[str, str, str, str], dict[str, np.ndarray]]
    """(task, agent, regime, memory) -> metric -> (trials,) normalized final scores."""
    collapsed: dict[tuple[str, str, str, str], np.ndarray]
    """(task, agent, regime, memory) -> (trials,) bool."""
    zero: dict[str, dict[str, float]]
    """task -> metric -> the random policy's raw score."""
    one: dict[str, dict[str, float]]
    """task -> metric -> the reference's raw score."""
    one_source: dict[str, str]
    """task -> "planner" or "best seen"."""
    seconds: dict[str, float]
    """run name -> seconds its jobs took."""
    numerics: tuple[str, ...] = ()
    """The numerics (version, ISA XLA targeted) the jobs were made under, as "version N, ISA",
    each once; "not recorded" for jobs whose manifests name none."""
    shares: dict[str, str] = dataclasses.field(default_factory=dict)
    """regime -> its memories' capacity C as a share of the run's experiences ("1/40")."""
    kernels: dict[tuple[str, str, str, str], dict[str, KernelHealth]] = dataclasses.field(
        default_factory=dict
    )
    """(task, agent, regime, memory) -> each KDE memory's kernel health after training (over
    trials, :meth:`~retain.engine.results.RunResult.kernel_health`), by memory name."""

    def regime(self, regime: str) -> str:
        """``regime`` as the tables name it: with its memories' share of the run."""
        share = self.shares.get(regime)
        return f"{regime} (C {share})" if share else regime


def _normalize(value: np.ndarray, zero: float, one: float) -> np.ndarray:
    gap = one - zero
    return (np.asarray(value, np.float64) - zero) / (gap if abs(gap) > 1e-12 else 1.0)


def scores(out: str | os.PathLike, stored: tuple | None = None) -> Scores:
    """The normalized scores of the benchmark in ``out``; ValueError naming an unfinished cell
    (rerun the same ``retain benchmark`` command to finish it). ``stored``: what
    :func:`stored_benchmark` read from ``out``, if the caller has it."""
    spec, _, seed = stored_benchmark(out) if stored is None else stored
    found = cells(spec, seed)
    results: dict[Cell, RunResult] = {cell: collect(cell.run, out) for cell in found}
    zero: dict[str, dict[str, float]] = {}
    one: dict[str, dict[str, float]] = {}
    source: dict[str, str] = {}
    for task in spec.tasks:
        config = next(c.run.config for c in found if c.task == task)
        z_task, z_general = cached_random_scores(config, out, seed)
        zero[task] = {"task": z_task, "generalization": z_general}
        if has_model(config.params):
            reference = cached_reference(config, out, seed)
            one[task] = {"task": reference.task, "generalization": reference.generalization}
            source[task] = "planner"
        else:
            held = [r for c, r in results.items() if c.task == task]
            one[task] = {
                metric: float(max(stats.final(getattr(r, metric)).max() for r in held))
                for metric in METRICS
            }
            source[task] = "best seen"
    final: dict[tuple[str, str, str, str], dict[str, np.ndarray]] = {}
    broke: dict[tuple[str, str, str, str], np.ndarray] = {}
    for cell, result in results.items():
        key = (cell.task, cell.agent, cell.regime, cell.memory)
        zeros, ones = zero[cell.task], one[cell.task]
        final[key] = {
            m: _normalize(stats.final(getattr(result, m)), zeros[m], ones[m]) for m in METRICS
        }
        curves = _normalize(result.task, zero[cell.task]["task"], one[cell.task]["task"])
        broke[key] = stats.collapsed(curves, margin=COLLAPSE_MARGIN)
    return Scores(
        cells=found,
        final=final,
        collapsed=broke,
        zero=zero,
        one=one,
        one_source=source,
        seconds={cell.run.name: results[cell].seconds for cell in found},
        shares={regime: memory_shares(spec, regime) for regime in spec.regimes},
        kernels={
            (c.task, c.agent, c.regime, c.memory): {
                name: results[c].kernel_health(name) for name in results[c].kernel
            }
            for c in found
        },
        numerics=tuple(
            sorted(
                {
                    "not recorded"
                    if r.numerics is None
                    else f"version {r.numerics['numerics_version']}, {r.numerics['isa']}"
                    for r in results.values()
                }
            )
        ),
    )


# ------------------------------------------------------------------------------ aggregates


def holm(p_values: list[float], alpha: float = ALPHA) -> list[bool]:
    """Holm-Bonferroni: which of the hypotheses are rejected at family-wise level ``alpha``
    (their adjusted p, :func:`retain.experiments.robustness.holm`, below it)."""
    return [bool(p < alpha) for p in robustness.holm(p_values)]


@dataclasses.dataclass(frozen=True)
class Decision:
    """FIFO + KDE against FIFO on one task × agent cell, for one direction."""

    task: str
    agent: str
    metric: str
    mean_method: float
    mean_fifo: float
    p_value: float
    verdict: str  # "better", "worse" or "not distinguishable"


def decide_direction(
    scored: Scores, metric: str, regime: str = "decay", method: str = PAPER_METHOD
) -> list[Decision]:
    """``method`` against FIFO on every task × agent cell of ``regime`` for ``metric``: two-sided
    Welch t-tests, Holm-corrected over the cells at family-wise :data:`ALPHA`."""
    pairs = sorted(
        {(c.task, c.agent) for c in scored.cells if c.regime == regime and c.memory == method}
    )
    tests = []
    for task, agent in pairs:
        a = scored.final[(task, agent, regime, method)][metric]
        b = scored.final[(task, agent, regime, BASELINE)][metric]
        if np.ptp(np.concatenate([a, b])) == 0:
            p = 1.0
        else:
            p = float(scipy_stats.ttest_ind(a, b, equal_var=False).pvalue)
        tests.append((task, agent, float(a.mean()), float(b.mean()), p if np.isfinite(p) else 1.0))
    rejected = holm([t[4] for t in tests])
    decisions = []
    for (task, agent, mean_a, mean_b, p), hit in zip(tests, rejected, strict=True):
        verdict = ("better" if mean_a > mean_b else "worse") if hit else "not distinguishable"
        decisions.append(Decision(task, agent, metric, mean_a, mean_b, p, verdict))
    return decisions


# ------------------------------------------------------------------------------ the report


def _groups(scored: Scores) -> list[tuple[str, str]]:
    return list(dict.fromkeys((c.agent, c.regime) for c in scored.cells))


def _memories(scored: Scores, agent: str, regime: str) -> list[str]:
    return list(
        dict.fromkeys(c.memory for c in scored.cells if (c.agent, c.regime) == (agent, regime))
    )


def _tasks(scored: Scores) -> list[str]:
    return list(dict.fromkeys(c.task for c in scored.cells))


def _per_task(scored: Scores, agent: str, regime: str, memory: str, metric: str) -> list:
    """One array per task that ran (agent, regime, memory): a scale may leave a pair out."""
    return [
        scored.final[(t, agent, regime, memory)][metric]
        for t in _tasks(scored)
        if (t, agent, regime, memory) in scored.final
    ]


def aggregate_table(scored: Scores, metric: str) -> list[str]:
    """Markdown rows: IQM [95% CI] per agent × regime (rows) and memory (columns)."""
    memories = list(dict.fromkeys(c.memory for c in scored.cells))
    lines = [
        "| agent | regime | " + " | ".join(memory_label(m) for m in memories) + " |",
        "| --- | --- |" + " --- |" * len(memories),
    ]
    for agent, regime in _groups(scored):
        held = _memories(scored, agent, regime)
        row = []
        for memory in memories:
            if memory not in held:
                row.append("")
                continue
            point, low, high = stats.iqm_interval(_per_task(scored, agent, regime, memory, metric))
            row.append(f"{point:.2f} [{low:.2f}, {high:.2f}]")
        lines.append(f"| {agent} | {scored.regime(regime)} | " + " | ".join(row) + " |")
    return lines


def improvement_table(scored: Scores, metric: str) -> list[str]:
    """Markdown rows: P(memory > FIFO) [95% CI] per agent × regime and memory; bold where the
    interval excludes 0.5."""
    memories = [m for m in dict.fromkeys(c.memory for c in scored.cells) if m != BASELINE]
    lines = [
        "| agent | regime | " + " | ".join(memory_label(m) for m in memories) + " |",
        "| --- | --- |" + " --- |" * len(memories),
    ]
    for agent, regime in _groups(scored):
        held = _memories(scored, agent, regime)
        fifo = _per_task(scored, agent, regime, BASELINE, metric)
        row = []
        for memory in memories:
            if memory not in held:
                row.append("")
                continue
            p, low, high = stats.probability_of_improvement(
                _per_task(scored, agent, regime, memory, metric), fifo
            )
            text = f"{p:.2f} [{low:.2f}, {high:.2f}]"
            row.append(f"**{text}**" if low > 0.5 or high < 0.5 else text)
        lines.append(f"| {agent} | {scored.regime(regime)} | " + " | ".join(row) + " |")
    return lines


def budget_table(scored: Scores, spec: BenchmarkScale) -> list[str]:
    """Markdown rows: each task's run (episodes × steps, experiences) and its memories'
    capacity C per regime, with C's share of the run."""
    regimes = list(scored.shares)
    lines = [
        "| task | episodes × steps | experiences | "
        + " | ".join(f"C, {regime}" for regime in regimes)
        + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in regimes) + " |",
    ]
    for task in _tasks(scored):
        episodes, steps, _ = spec.budget(task)
        run = episodes * steps
        sizes = []
        for regime in regimes:
            held = [
                c.run.config
                for c in scored.cells
                if (c.task, c.regime, c.memory) == (task, regime, BASELINE)
            ]
            capacity = held[0].capacity if held else None
            sizes.append(f"{capacity:,} (1/{run / capacity:.3g})" if capacity else "")
        lines.append(f"| {task} | {episodes} × {steps} | {run:,} | " + " | ".join(sizes) + " |")
    return lines


def task_table(scored: Scores, task: str) -> list[str]:
    """Markdown rows for one task: mean normalized final task / generalization score per
    agent × regime (rows) and memory (columns), collapsed trials after a dot."""
    memories = list(dict.fromkeys(c.memory for c in scored.cells if c.task == task))
    lines = [
        "| agent | regime | " + " | ".join(memory_label(m) for m in memories) + " |",
        "| --- | --- |" + " --- |" * len(memories),
    ]
    for agent, regime in _groups(scored):
        row = []
        for memory in memories:
            key = (task, agent, regime, memory)
            if key not in scored.final:
                row.append("")
                continue
            values, broke = scored.final[key], scored.collapsed[key]
            text = f"{values['task'].mean():.2f} / {values['generalization'].mean():.2f}"
            if broke.any():
                text += f" · {int(broke.sum())}/{len(broke)}"
            row.append(text)
        lines.append(f"| {agent} | {scored.regime(regime)} | " + " | ".join(row) + " |")
    return lines


def collapse_table(scored: Scores) -> list[str]:
    """Markdown rows: collapsed trials / trials per agent × regime (rows) and memory (columns),
    every task pooled."""
    memories = list(dict.fromkeys(c.memory for c in scored.cells))
    lines = [
        "| agent | regime | " + " | ".join(memory_label(m) for m in memories) + " |",
        "| --- | --- |" + " --- |" * len(memories),
    ]
    for agent, regime in _groups(scored):
        row = []
        for memory in memories:
            held = [
                scored.collapsed[(t, agent, regime, memory)]
                for t in _tasks(scored)
                if (t, agent, regime, memory) in scored.collapsed
            ]
            if not held:
                row.append("")
                continue
            broke = np.concatenate(held)
            row.append(f"{int(broke.sum())}/{len(broke)}")
        lines.append(f"| {agent} | {scored.regime(regime)} | " + " | ".join(row) + " |")
    return lines


def kernel_table(scored: Scores) -> list[str]:
    """Each cell's KDE memories after training: the C in use, the neighbours' kernel mass,
    the isolated share (:func:`retain.memory.diagnostics.kernel_health`). No lines when no
    cell recorded a kernel (no KDE memory, or results written before it was recorded)."""
    rows = [
        f"| {task} | {agent} | {scored.regime(regime)} | {memory_label(memory)} | {name} | "
        f"{kernel_cells(health)} |"
        for (task, agent, regime, memory), found in scored.kernels.items()
        for name, health in found.items()
    ]
    if not rows:
        return []
    return [
        "## Kernels",
        "",
        "Each KDE memory's kernel at the end of training: the median over trials of the kernel "
        "constant C in use and of the kernel mass an experience gets from its neighbours, and "
        f"the mean share of isolated experiences; below a mass of {DEGENERATE_MASS:g} the "
        "kernel has degenerated and retention is an arbitrary choice (docs/memory.md).",
        "",
        "| task | agent | regime | memory | kept by | C | neighbours' mass | isolated |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
    ]


def direction_lines(decisions: list[Decision], what: str) -> list[str]:
    """A direction's per-cell decisions as markdown, with its counts first."""
    counts = {v: sum(d.verdict == v for d in decisions) for v in ("better", "worse")}
    counts["not distinguishable"] = len(decisions) - counts["better"] - counts["worse"]
    lines = [
        f"**{what}**: FIFO + KDE (β = 0.25) better than FIFO on {counts['better']} of "
        f"{len(decisions)} task × agent cells, worse on {counts['worse']}, not distinguishable "
        f"on {counts['not distinguishable']} (two-sided Welch t-tests, Holm-corrected over the "
        f"{len(decisions)} cells, family-wise α = {ALPHA}).",
        "",
        "| task | agent | FIFO + KDE | FIFO | p | Holm verdict |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {d.task} | {d.agent} | {d.mean_method:.3f} | {d.mean_fifo:.3f} | {d.p_value:.3g} | "
        f"{d.verdict} |"
        for d in decisions
    ]
    return lines


def other_regimes(scored: Scores) -> list[str]:
    """The same decisions under every regime but ``decay``, as counts and per-cell tables (each
    regime and metric its own Holm family)."""
    regimes = [r for r in dict.fromkeys(c.regime for c in scored.cells) if r != "decay"]
    regimes = [r for r in regimes if any(c.memory == PAPER_METHOD for c in scored.cells
                                         if c.regime == r)]  # fmt: skip
    if not regimes:
        return []
    lines = [
        "## The same tests under the other regimes",
        "",
        "FIFO + KDE (β = 0.25) against FIFO, cells better / worse / not distinguishable, each "
        f"regime and metric Holm-corrected over its own cells (family-wise α = {ALPHA}).",
        "",
        "| regime | metric | better | worse | not distinguishable |",
        "| --- | --- | --- | --- | --- |",
    ]
    details: list[str] = []
    for regime in regimes:
        for metric in METRICS:
            decisions = decide_direction(scored, metric, regime)
            counts = [sum(d.verdict == v for d in decisions) for v in VERDICTS]
            lines.append(f"| {regime} | {metric} | " + " | ".join(map(str, counts)) + " |")
            details += ["", *direction_lines(decisions, f"{metric}, regime {regime}")]
    return [*lines, *details, ""]


def learner_check(scored: Scores) -> list[str]:
    """Markdown: each task × agent's FIFO under persistent exploration, its mean normalized
    final task score with a 90% t-interval, and whether it reaches :data:`LEARNER_BAR` where
    the task has one; no lines if the benchmark ran no such cell."""
    keys = [k for k in scored.final if k[2] == CHECK_REGIME and k[3] == CHECK_MEMORY]
    if not keys:
        return []
    lines = [
        "## The learners' check",
        "",
        "Does each learner learn the task at all? FIFO under persistent exploration, the usual "
        "benchmark setting: mean normalized final task score over trials (90% t-interval). "
        "Where a task has a bar, a cell below it says more about the learner than about any "
        "memory.",
        "",
        "| task | agent | FIFO, persistent | bar | |",
        "| --- | --- | --- | --- | --- |",
    ]
    for task, agent, _, _ in keys:
        values = scored.final[(task, agent, CHECK_REGIME, CHECK_MEMORY)]["task"]
        mean, half = mean_ci(values)
        bar = LEARNER_BAR.get(task)
        verdict = "" if bar is None else ("reached" if mean >= bar else "**below**")
        spread = f" ± {half:.2f}" if np.isfinite(half) else ""
        lines.append(
            f"| {task} | {agent} | {mean:.2f}{spread} | {'' if bar is None else bar} | {verdict} |"
        )
    return [*lines, ""]


def cost_lines(scored: Scores) -> list[str]:
    """Markdown: each task × agent's measured job seconds beside what the packaged default
    cost model (``cost_model.toml``) estimated for its cells and their programs."""
    model = read_cost_model(DEFAULT_COST_MODEL)
    measured: dict[str, float] = {}
    estimated: dict[str, float] = {}
    programs: set[tuple] = set()
    for cell in scored.cells:
        key = f"{cell.task} · {cell.agent}"
        measured[key] = measured.get(key, 0.0) + scored.seconds[cell.run.name]
        estimated[key] = estimated.get(key, 0.0) + cell_seconds(cell, model)
        if program_of(cell) not in programs:
            programs.add(program_of(cell))
            estimated[key] += compile_seconds(cell.task, model)
    total, guess = sum(measured.values()), sum(estimated.values())
    return [
        "## Job times",
        "",
        "Seconds of training per task × agent (every regime and memory; compile included), "
        f"beside the estimate of the packaged default cost model (measured on {model.machine}, "
        f"{model.measured}); every job's time: "
        "[job_times.csv](job_times.csv).",
        "",
        "| task · agent | seconds | estimated | measured / estimated |",
        "| --- | --- | --- | --- |",
        *[
            f"| {k} | {v:.0f} | {estimated[k]:.0f} | {v / estimated[k]:.2f} |"
            for k, v in measured.items()
        ],
        f"| all | {total:.0f} | {guess:.0f} | {total / guess:.2f} |",
        "",
    ]


#: The three verdicts of a decision.
VERDICTS = ("better", "worse", "not distinguishable")


def render_benchmark(out: str | os.PathLike) -> Path:
    """Write ``out/benchmark.md``, the profiles and aggregates as PNG/PDF, and
    ``out/job_times.csv``; returns the report's path."""
    out = Path(out)
    began = time.perf_counter()
    stored = stored_benchmark(out)
    spec, scale, seed = stored
    scored = scores(out, stored)
    tasks = _tasks(scored)
    drawn = figures(scored, out)
    total = sum(scored.seconds.values())
    lines = [
        f"# Which memory for my problem: benchmark at scale `{scale}`",
        "",
        f"{len(tasks)} tasks × {len(spec.agents)} agents × {len(spec.regimes)} regimes; "
        f"{len(scored.cells)} cells of {spec.trials} trials; seed {seed}. Learners: "
        f"{spec.learner}, {LEARNERS[spec.learner]}"
        + (f", {spec.updates_per_episode} updates per episode" if spec.updates_per_episode else "")
        + f". Training took {total / 60:.1f} min of job time. Numerics: "
        f"{'; '.join(scored.numerics)} (docs/protocol.md).",
        "",
        *budget_table(scored, spec),
        "",
        *learner_check(scored),
        "How to read it: docs/guide.md. Normalized score 0 = a uniformly random policy, 1 = the "
        "reference (below); final = the mean of a trial's last 10% of evaluations. Intervals "
        f"are stratified-bootstrap {stats.BOOTSTRAP_LEVEL:.0%} intervals over trials within tasks "
        f"({stats.RESAMPLES} resamples).",
        "",
        "## The paper's two directions, per task and agent",
        "",
        *direction_lines(
            decide_direction(scored, "task"), "Task performance after exploration decays"
        ),
        "",
        *direction_lines(decide_direction(scored, "generalization"), "Generalization"),
        "",
        *other_regimes(scored),
        "## IQM of normalized final task performance",
        "",
        *aggregate_table(scored, "task"),
        "",
        "## IQM of normalized final generalization",
        "",
        *aggregate_table(scored, "generalization"),
        "",
        "## Probability of improvement over FIFO: task performance",
        "",
        "P(a trial of the memory scores above a trial of FIFO on the same task), averaged over "
        "tasks; bold: the 95% interval excludes 0.5.",
        "",
        *improvement_table(scored, "task"),
        "",
        "## Probability of improvement over FIFO: generalization",
        "",
        *improvement_table(scored, "generalization"),
        "",
        "## Collapsed trials",
        "",
        "Trials whose final normalized task score fell more than "
        f"{COLLAPSE_MARGIN} below their own best window of the same length, every task pooled.",
        "",
        *collapse_table(scored),
        "",
        *kernel_table(scored),
        "## Performance profiles",
        "",
        *[f"![{path.stem}]({path.name})" for path in drawn if path.suffix == ".png"],
        "",
        "## Per task",
        "",
        "Mean normalized final task / generalization score over trials; after a dot, trials "
        f"that collapsed (final task score below their own best window by more than "
        f"{COLLAPSE_MARGIN} of the random-to-reference gap).",
        "",
    ]
    for task in tasks:
        zero, one = scored.zero[task], scored.one[task]
        config = next(c.run.config for c in scored.cells if c.task == task)
        unit, factor = score_unit(config.params, config.steps)
        lines += [
            f"### {task}",
            "",
            f"0 = random policy (task {zero['task'] * factor:.4g}, generalization "
            f"{zero['generalization'] * factor:.4g}); 1 = {scored.one_source[task]} (task "
            f"{one['task'] * factor:.4g}, generalization {one['generalization'] * factor:.4g}), "
            f"{unit}.",
            "",
            *task_table(scored, task),
            "",
        ]
    rows = ["run,trials,seconds"]
    for job in jobs_of(scored.cells, spec):
        rows.append(f"{job.run.name},{job.last - job.first},{scored.seconds[job.run.name]:.1f}")
    write_atomic(out / "job_times.csv", ("\n".join(rows) + "\n").encode())
    lines += [
        *cost_lines(scored),
        f"Report rendered in {time.perf_counter() - began:.0f} s.",
        "",
    ]
    return write_atomic(out / "benchmark.md", "\n".join(lines).encode())


def pooled(scored: Scores, regime: str, memory: str, metric: str) -> list[np.ndarray]:
    """One (trials,) array per (task, agent) of ``regime`` that ran ``memory``: the strata of
    an aggregate over agents."""
    return [
        scored.final[(c.task, c.agent, regime, memory)][metric]
        for c in scored.cells
        if c.regime == regime and c.memory == memory
    ]


def figures(scored: Scores, out: Path) -> list[Path]:
    """``out/benchmark-profiles.{png,pdf}`` (performance profiles per regime and metric, all
    agents pooled) and ``out/benchmark-iqm.{png,pdf}`` (IQM and intervals per agent)."""
    from retain.experiments import plots

    regimes = list(dict.fromkeys(c.regime for c in scored.cells))
    memories = list(dict.fromkeys(c.memory for c in scored.cells))
    curves = {
        (metric, regime): {
            memory: stats.profile(strata)
            for memory in memories
            if (strata := pooled(scored, regime, memory, metric))
        }
        for metric in METRICS
        for regime in regimes
    }
    intervals = {
        (metric, regime): {
            (agent, memory): stats.iqm_interval(_per_task(scored, agent, regime, memory, metric))
            for agent, r in _groups(scored)
            if r == regime
            for memory in _memories(scored, agent, regime)
        }
        for metric in METRICS
        for regime in regimes
    }
    labels = {m: memory_label(m) for m in memories}
    return [
        *plots.performance_profiles(
            curves, stats.TAUS, labels, out / "benchmark-profiles",
            "Performance profiles (all agents and tasks pooled): share of runs above τ",
        ),
        *plots.interval_grid(
            intervals, labels, out / "benchmark-iqm",
            f"IQM of normalized final scores, {stats.BOOTSTRAP_LEVEL:.0%} stratified-bootstrap "
            "intervals",
        ),
    ]  # fmt: skip
