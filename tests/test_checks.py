"""The shared argument checks: one wording, bools and non-finite values refused."""

from __future__ import annotations

import math

import pytest

from retain._checks import require_int, require_number, require_positive
from retain.memory.retention import FIFO, KDE, retention_from_dict, retention_to_dict
from retain.memory.sampling import Prioritized, sampler_from_dict, sampler_to_dict


def test_require_int():
    assert require_int("n", 3, 1) == 3
    for bad in (0, True, 2.0, "3", None):
        with pytest.raises(ValueError, match="n must be an int >= 1"):
            require_int("n", bad, 1)
    with pytest.raises(ValueError, match=r"n must be an int in 1\.\.4, got 5"):
        require_int("n", 5, 1, 4)


def test_require_number():
    assert require_number("x", 1, 0.0, 1.0) == 1.0
    for bad in (math.nan, math.inf, -math.inf, True, "0.5", None):
        with pytest.raises(ValueError, match="x must be a finite number"):
            require_number("x", bad, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"in \[0, 1\), got 1"):
        require_number("x", 1.0, 0.0, 1.0, open_high=True)
    with pytest.raises(ValueError, match=r"in \(0, inf\), got 0"):
        require_positive("x", 0)


def test_policy_specs_round_trip_and_refuse_unknowns():
    kde = KDE(low=(0.0, 0.0), high=(1.0, 2.0), C=4.0)
    assert retention_from_dict(retention_to_dict(kde)) == kde
    assert retention_from_dict(retention_to_dict(FIFO())) == FIFO()
    per = Prioritized(alpha=0.5, beta=1.0)
    assert sampler_from_dict(sampler_to_dict(per)) == per
    with pytest.raises(ValueError, match="unknown retention policy 'lifo'"):
        retention_from_dict({"name": "lifo"})
    with pytest.raises(ValueError, match="bad fields for sampling policy 'prioritized'"):
        sampler_from_dict({"name": "prioritized", "gamma": 1})


def test_registration_refuses_what_could_not_be_saved_or_jitted():
    import dataclasses
    from typing import ClassVar

    from retain.memory import (
        ReplayMemory,
        RetentionPolicy,
        SamplingPolicy,
        register_retention,
        register_sampling,
    )

    class NotADataclass(RetentionPolicy):
        name: ClassVar[str] = "plain"

        def select(self, mem, item, key): ...

    with pytest.raises(ValueError, match="frozen dataclass"):
        register_retention(NotADataclass)

    @dataclasses.dataclass(frozen=True)
    class Nameless(SamplingPolicy):
        def draw(self, mem, key, batch_size): ...

    with pytest.raises(ValueError, match="class attribute `name`"):
        register_sampling(Nameless)

    @dataclasses.dataclass(frozen=True)
    class NoDraw(SamplingPolicy):  # the protocol's placeholder is no draw
        name: ClassVar[str] = "no-draw"

    with pytest.raises(ValueError, match=r"lacks \['draw'\]"):
        register_sampling(NoDraw)

    @dataclasses.dataclass(frozen=True)
    class Structural:  # matches the three methods, not the optional members
        name: ClassVar[str] = "structural"

        def init_aux(self, *sizes):
            return ()

        def select(self, mem, item, key): ...

        def update_aux(self, mem, slot, write, item): ...

    hooks = (
        "'uses_td_errors', 'needs_exploration', 'refresh_period', 'refresh', 'densities', "
        "'kernel_constant', "
    )
    with pytest.raises(ValueError, match=rf"lacks \[{hooks}'insert_cost'\]: .*subclass"):
        register_retention(Structural)
    with pytest.raises(ValueError, match=r"RetentionPolicy instance \(it lacks \['uses_td_errors'"):
        ReplayMemory(4, 1, 1, retention=Structural())

    @dataclasses.dataclass(frozen=True)
    class Impostor(RetentionPolicy):
        name: ClassVar[str] = "fifo"

        def select(self, mem, item, key): ...

    with pytest.raises(ValueError, match="'fifo' is taken by FIFO"):
        register_retention(Impostor)
    # unregistered policies work, but a memory holding one refuses to save (and writes nothing)
    memory = ReplayMemory(4, 1, 1, retention=dataclasses.replace(FIFO()))
    assert memory.to_bytes()
    unregistered = dataclasses.make_dataclass(
        "Unregistered", [], bases=(FIFO,), frozen=True, namespace={"name": "unregistered"}
    )
    with pytest.raises(ValueError, match="is not registered"):
        ReplayMemory(4, 1, 1, retention=unregistered()).to_bytes()
    with pytest.raises(ValueError, match="RetentionPolicy instance"):
        ReplayMemory(4, 1, 1, retention=FIFO)


# field: (a value away from its default, a config that reads it, one that never does)
IGNORED_FIELDS = {
    "capacity": (500, {}, {"memory": "custom"}),
    "uniform_capacity": (500, {"memory": "dual"}, {"memory": "kde"}),
    "beta": (0.5, {"memory": "dual"}, {"memory": "fifo"}),
    "beta_final": (0.5, {"memory": "dual"}, {"memory": "hypothetical"}),
    "beta_ramp_episodes": (10, {"memory": "dual", "beta_final": 0.5}, {"memory": "dual"}),
    "alpha": (0.2, {"memory": "hypothetical"}, {"memory": "dual"}),
    "synthetic": ("S", {"memory": "hypothetical"}, {"memory": "fifo"}),
    "kde_c": (3.0, {"memory": "fifo", "passive": True}, {"memory": "tde"}),
    "rank_alpha": (2.0, {"memory": "expl"}, {"memory": "tde"}),
    "sampling": ("prioritized", {}, {"memory": "custom"}),
    "per_alpha": (0.3, {"sampling": "prioritized"}, {"sampling": "rank"}),
    "per_beta": (0.3, {"sampling": "prioritized"}, {}),
    "per_rank_alpha": (0.3, {"sampling": "rank"}, {"sampling": "prioritized"}),
    "is_beta": (0.3, {"sampling": "fis"}, {"sampling": "rank"}),
    "is_beta_final": (0.3, {"sampling": "rank-is"}, {}),
    "fis_reuse": (2.0, {"sampling": "fis"}, {"sampling": "rank-is"}),
    "passive": (True, {}, {"memory": "custom"}),
}


def _config(**fields):
    from retain.engine.config import TrainConfig
    from retain.memory.layout import MemoryLayout, MemorySpec

    if fields.get("memory") == "custom":
        fields.setdefault("memories", MemoryLayout((MemorySpec(FIFO(), 100),)))
    return TrainConfig(**fields)


@pytest.mark.parametrize("name", sorted(IGNORED_FIELDS))
def test_a_config_field_its_memory_or_sampler_never_reads_is_refused(name):
    # `retain train --memory fifo --beta 0.5` trained FIFO and said nothing: another
    # experiment than the one asked for
    value, reader, ignorer = IGNORED_FIELDS[name]
    read = _config(**reader, **{name: value})
    # the table is right: the reader's layout changes with the field ...
    assert read.layout != _config(**reader).layout
    # ... and the ignorer's would not, so it is refused, naming the field and the choice
    with pytest.raises(
        ValueError, match=rf"memory='[a-z-]+', sampling='[a-z-]+' would ignore {name} \("
    ) as error:
        _config(**ignorer, **{name: value})
    assert f"memory={ignorer.get('memory', 'fifo')!r}" in str(error.value)


def test_every_preset_field_has_a_rule_for_when_it_is_read():
    import dataclasses

    from retain.engine.config import READ_WHEN, TrainConfig

    presets = {f.name for f in dataclasses.fields(TrainConfig) if f.metadata.get("preset")}
    assert presets - {"memory"} == set(READ_WHEN) == set(IGNORED_FIELDS)


@pytest.mark.parametrize(
    ("name", "value", "reader", "ignorer"),
    [
        ("theta", 0.3, {}, {"process": "random_walk"}),
        ("sigma", 0.3, {}, {"process": "random_walk"}),
        ("dt", 0.5, {}, {"process": "random_walk"}),
        ("walk_decay", 0.1, {"process": "random_walk"}, {}),
        ("walk_scale", 0.1, {"process": "random_walk"}, {}),
        ("decay", 0.99, {}, {"schedule": "linear"}),
        ("slope", 0.01, {"schedule": "linear"}, {}),
        ("floor", 0.2, {"schedule": "linear"}, {}),
    ],
)
def test_an_exploration_parameter_its_process_or_schedule_never_reads_is_refused(
    name, value, reader, ignorer
):
    import jax
    import jax.numpy as jnp

    from retain.engine.exploration import ExplorationConfig

    def trace(config):  # noise and ε over a few steps and episodes: what the engine reads
        noise, key = jnp.full(2, 0.5), jax.random.key(0)
        noise = config.start(noise)
        steps = [noise := config.step(noise, k) for k in jax.random.split(key, 3)]
        return jnp.stack(steps), jnp.stack([config.scale(k) for k in (0, 100, 800)])

    read = ExplorationConfig(**reader, **{name: value})
    changed = [
        bool(jnp.any(a != b))
        for a, b in zip(trace(read), trace(ExplorationConfig(**reader)), strict=True)
    ]
    assert any(changed)
    with pytest.raises(ValueError, match=rf"would ignore {name} \("):
        ExplorationConfig(**ignorer, **{name: value})


def test_a_choice_laid_over_a_base_resets_what_the_base_set_for_the_old_choice():
    # a quick scale compresses ε's decay; the authors-code profile switches to a linear
    # schedule, which never reads the decay: the decay goes back to its default, not refused
    from retain.engine.config import TrainConfig
    from retain.engine.exploration import ExplorationConfig
    from retain.engine.profiles import apply_overrides, profile_config

    base = TrainConfig(memory="dual", beta=0.5, exploration=ExplorationConfig(decay=0.99))
    authors = profile_config(base, "authors-code")
    assert authors.exploration.schedule == "linear"
    assert authors.exploration.decay == ExplorationConfig().decay
    assert authors.beta == 0.5  # dual still reads it
    fifo = apply_overrides(base, {"memory": "fifo"}, "method fifo")
    assert fifo.beta == TrainConfig().beta
    # what the overrides set themselves is checked, never reset
    with pytest.raises(ValueError, match=r"variant x: .*would ignore decay"):
        apply_overrides(
            base, {"exploration.schedule": "linear", "exploration.decay": 0.9}, "variant x"
        )
    with pytest.raises(ValueError, match=r"method y: .*would ignore beta"):
        apply_overrides(base, {"memory": "fifo", "beta": 0.3}, "method y")


def test_an_unknown_name_gets_the_closest_known_one():
    from retain.engine import TrainConfig

    for field, value, hint in (
        ("memory", "dula", "'dual'"),
        ("task", "Pendulum-v1", "'gymnax/Pendulum-v1'"),
        ("agent", "td4", "'td3'"),
        ("sampling", "prioritised", "'prioritized'"),
    ):
        with pytest.raises(ValueError, match=rf"{value!r} \(did you mean {hint}\?\); choose"):
            TrainConfig(**{field: value})
    with pytest.raises(ValueError, match=r"unknown task 'cartpole'; choose"):  # nothing close
        TrainConfig(task="cartpole")
    with pytest.raises(ValueError, match=r"set eval_every \(--eval-every\) to a divisor of 4"):
        TrainConfig(episodes=4)


def test_a_saved_policy_of_a_scripts_own_is_told_to_move_to_a_module():
    from retain.memory.policy import UnknownPolicyError

    script = UnknownPolicyError("retention", "mine", "__main__", ["fifo"])
    assert "move the class into a module of its own" in str(script)
    assert "--import __main__" not in str(script)
    module = UnknownPolicyError("retention", "mine", "my_lab", ["fifo"])
    assert "pass `--import my_lab`" in str(module)
