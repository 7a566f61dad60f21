"""What decides which configurations share a compiled program: the engine's program keys.

:mod:`retain.engine.training` is the algorithm; this module is the policy by which the driver
(:mod:`retain.engine.driver`) compiles it in parts and shares the parts between
configurations. A configuration's program for a stage is keyed by :func:`stage_config`: the
configuration with every field the stage does not read (:data:`UNREAD_BY`) or takes as an input
(:data:`TAKEN_AS_INPUTS`, values in :func:`stage_inputs`) reset to its default, after
:func:`structural` has replaced the memory layout's traced values by placeholders.
:func:`compiler_options` gives each program's XLA options. A field listed wrongly here would
change results; the tests of the staged driver against the single program
(``training.train_trials``) would show it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable

from retain.engine.config import AGENT_GROUPS, OPTION_GROUPS, TrainConfig
from retain.engine.training import StageInputs, runs_own_task, setup, task_dims
from retain.envs.task import simulator, task_inputs
from retain.memory import core

#: The tables (UNREAD_BY, TAKEN_AS_INPUTS, BUILT_INTO_ROLLOUT) are module constants, read in
#: the source: frozensets have no stable printed order for the API reference.
__all__ = [
    "compiler_options",
    "program_keys",
    "stage_config",
    "stage_inputs",
    "structural",
]


def structural(config: TrainConfig) -> TrainConfig:
    """``config`` with its layout's traced values set to placeholders: the key under which its
    compiled program is cached. Its layout is explicit (memory="custom") and the preset fields
    that built it are reset, so configs that differ only in traced values map to one key."""
    return config.explicit(config.layout.structural())


#: Magman's constants that change neither the state nor the action box (only the dynamics and
#: the reward).
_PHYSICS_CONSTANTS = frozenset({"coil_origin", "rail_bounce", "rail_penalty", "reward_scale"})


def _in_groups(*names: str) -> frozenset[str]:
    """``names`` as fields of every built-in agent's group ("ddpg.x", "td3.x", "sac.x")."""
    return frozenset(f"{group}.{name}" for group in AGENT_GROUPS for name in names)


#: The learner fields no stage but the updates (and the passive memories' TD errors) reads,
#: and the warm-up, which the rollout and the updates read.
_LEARNING = _in_groups(
    "actor_lr", "critic_lr", "tau", "batch_size", "updates_per_episode", "last_layer_init"
) | _in_groups("learning_starts")
#: The agent fields that decide the form of its acting parameters and how it explores (SAC's
#: gSDE: its layers, log σ and a noise key, a matrix drawn every so many steps), which every
#: stage holding or running the agent reads.
_POLICY_FORM = frozenset({"sac.use_sde", "sac.sde_sample_freq"})
#: Every field of the agents' groups (a config that does not run an agent keeps its group at
#: the defaults, so listing a group's field where the stage ignores it costs nothing) but
#: those of the policy's form.
_AGENT_FIELDS = (
    frozenset(
        f"{group}.{f.name}"
        for group in AGENT_GROUPS
        for f in dataclasses.fields(OPTION_GROUPS[group])
    )
    - _POLICY_FORM
)
#: Every field of the agents' groups but the warm-up, which the rollout reads, and the
#: policy's form.
_ALL_BUT_WARMUP = _AGENT_FIELDS - _in_groups("learning_starts")


#: What each stage does not read, by TrainConfig field ("ddpg.x": a DDPGConfig field; "layout":
#: the memories and their preset fields). :func:`stage_config` resets these to their defaults,
#: so configurations that differ only there share the stage's compiled program. A field left
#: out here only costs sharing; one listed wrongly would change results, which the tests of the
#: staged driver against the single program (``train_trials``) would show.
UNREAD_BY: dict[str, frozenset[str]] = {
    "act": frozenset(
        {"layout", "replacement", "trials", "seed", "episodes", "eval_every"} | _ALL_BUT_WARMUP
    ),
    # the passive TDE's errors read the agent's target (its own group included)
    "remember": frozenset(
        {"exploration", "replacement", "trials", "seed", "episodes", "eval_every"} | _LEARNING
    ),
    # the updates learn from the memories: the writer and the passive observers are not read
    "update": frozenset(
        {"writer", "observers", "exploration"}
        | _PHYSICS_CONSTANTS
        | {"trials", "seed", "eval_every"}
        | _in_groups("last_layer_init")
    ),
    # a fresh trial: empty memories around given networks, key and knobs
    "assemble": frozenset(
        {"exploration", "replacement", "steps", "trials", "seed", "episodes", "eval_every"}
        | _PHYSICS_CONSTANTS
        | _AGENT_FIELDS
    ),
    # the networks' init (its agent is the key): only their sizes are read (the layers'
    # bounds are the program's inputs); Adam's state starts at zero whatever the learning rate
    # (SAC's initial temperature is read)
    "init": frozenset(
        _in_groups("gamma")
        | {"td3.policy_delay", "td3.target_noise", "td3.target_noise_clip"}
        | {"sac.temperature_lr", "sac.target_entropy"}
        | _LEARNING
    ),
    # the evaluation reports eq. 10, whatever the learner's reward (scale, rail penalty)
    "evaluate": frozenset(
        {"layout", "exploration", "replacement", "trials", "seed", "episodes", "eval_every"}
        | {"reward_scale", "rail_penalty"}
        | _AGENT_FIELDS
    ),
}


#: The fields of ε_k's schedule, which the rollout takes as inputs (:class:`StageInputs`).
_SCHEDULE = frozenset(
    f"exploration.{name}"
    for name in ("schedule", "epsilon0", "decay", "slope", "floor", "stop_episode")
)
#: The task constants the rollout builds in rather than takes as inputs: with the rail ends'
#: bounce speed as an input, XLA rounded the rollout's mean reward differently (measured on
#: the open-choices smoke cells); the evaluation and the writes keep their bits with it.
BUILT_INTO_ROLLOUT = frozenset({"rail_bounce"})
#: What each stage's program takes as inputs (:class:`StageInputs`) instead of building it in:
#: its key (:func:`stage_config`) resets these too. The writes take the task's constants only
#: where a writer runs the config's own task (see :func:`stage_config`).
TAKEN_AS_INPUTS: dict[str, frozenset[str]] = {
    "act": (_PHYSICS_CONSTANTS - BUILT_INTO_ROLLOUT) | _SCHEDULE,
    "evaluate": _PHYSICS_CONSTANTS,
}


def stage_config(config: TrainConfig, stage: str) -> TrainConfig:
    """``config`` with the fields that ``stage`` ("act", "remember", "update", "evaluate",
    "assemble" or "init") does not read (see :data:`UNREAD_BY`), or takes as inputs (see
    :data:`TAKEN_AS_INPUTS`), reset to their defaults: the key of its program."""
    unread = UNREAD_BY[stage] | TAKEN_AS_INPUTS.get(stage, frozenset())
    writer = setup(config).layout.writer
    own_task = runs_own_task(config)
    if stage == "remember" and (writer is None or own_task):
        # the writes run the model only in a writer (hypothetical); one that runs the config's
        # own task takes its constants as inputs
        unread = unread | _PHYSICS_CONSTANTS
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    defaults = TrainConfig()
    changes = {name: getattr(defaults, name) for name in unread if name in fields}
    if stage == "remember" and own_task and config.memories is not None:
        # an explicit layout holds the writer: its simulator becomes the reset task's
        reset = dataclasses.replace(config, **{n: changes[n] for n in _PHYSICS_CONSTANTS})
        simulate = simulator(reset.params)
        changes["memories"] = dataclasses.replace(
            config.memories, writer=dataclasses.replace(writer, simulate=simulate)
        )
    if "eval_every" in changes and "episodes" not in unread:
        changes["eval_every"] = 1  # divides any kept number of episodes
    presets = {name: f.default for name, f in fields.items() if f.metadata.get("preset")}
    if "layout" in unread:
        changes.update(presets, memories=None)
    elif {"writer", "observers"} <= unread:
        learned = dataclasses.replace(config.layout, writer=None, observers=())
        changes.update(presets, memory="custom", memories=learned)
    for group, kind in OPTION_GROUPS.items():
        base = kind()
        nested = {name.split(".", 1)[1] for name in unread if name.startswith(f"{group}.")}
        if nested and group not in unread:
            changes[group] = dataclasses.replace(
                getattr(config, group), **{name: getattr(base, name) for name in nested}
            )
    return dataclasses.replace(config, **changes)


def stage_inputs(config: TrainConfig, stage: str) -> StageInputs:
    """The :class:`~retain.engine.training.StageInputs` that ``stage``'s program ("act",
    "remember" or "evaluate") takes for ``config``: its task's ``inputs()`` (see
    :attr:`~retain.envs.magman.MagmanParams.INPUTS`), less those the stage builds in
    (:data:`BUILT_INTO_ROLLOUT`), and its exploration schedule."""
    built_in = BUILT_INTO_ROLLOUT if stage == "act" else frozenset()
    task = {k: v for k, v in task_inputs(config.params).items() if k not in built_in}
    return StageInputs(task, config.exploration.schedule_values())


def program_keys(config: TrainConfig) -> dict[str, Hashable]:
    """The key of each program :func:`~retain.engine.driver.run` compiles for ``config``, by
    stage ("init", "assemble", "act", "remember", "update", "evaluate"): configs with equal
    keys share that program, compiled once per process and then read from the compile cache
    (if one is on). Schedulers use them to keep two workers from compiling one program at the
    same time."""
    config = structural(config)
    return {
        # e.g. the updates-per-episode variants share the networks' init, and the last-layer
        # inits too: the layers' bounds are the program's inputs
        "init": (stage_config(config, "init").learner, *task_dims(config)),
        "assemble": stage_config(config, "assemble"),
        # The episode's three stages and the evaluation, each its own program keyed by only
        # the fields it reads (:func:`stage_config`): configs that differ elsewhere share it,
        # e.g. one rollout for every memory layout of a task, one update for every physics
        # variant.
        **{name: stage_config(config, name) for name in ("act", "remember", "update", "evaluate")},
    }


def compiler_options(name: str, config: TrainConfig) -> dict | None:
    """XLA options of stage ``name``'s program for ``config``: a remember stage that only
    writes memories is compiled as the memories compile their writes
    (:data:`~retain.memory.core.WRITE_COMPILER_OPTIONS`); every stage that runs the networks
    keeps XLA's defaults (None), including a remember stage with a writer (its policy) or with
    passive memories that keep TD errors (the critic): wider vectors change the networks'
    rounding (measured, in the updates and in a passive TDE memory's contents)."""
    if name != "remember":
        return None
    layout = setup(config).layout
    runs_networks = layout.writer is not None or any(s.uses_td_errors for s in layout.observers)
    return None if runs_networks else core.WRITE_COMPILER_OPTIONS
