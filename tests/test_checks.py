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

    from retain.memory import ReplayMemory, register_retention, register_sampling

    class NotADataclass:
        name: ClassVar[str] = "plain"

        def init_aux(self, *sizes):
            return ()

        def select(self, mem, item, key): ...

        def update_aux(self, mem, slot, write, item): ...

    with pytest.raises(ValueError, match="frozen dataclass"):
        register_retention(NotADataclass)

    @dataclasses.dataclass(frozen=True)
    class Nameless:
        def draw(self, mem, key, batch_size): ...

    with pytest.raises(ValueError, match="class attribute `name`"):
        register_sampling(Nameless)

    @dataclasses.dataclass(frozen=True)
    class NoDraw:
        name: ClassVar[str] = "no-draw"

    with pytest.raises(ValueError, match=r"lacks method\(s\) \['draw'\]"):
        register_sampling(NoDraw)

    @dataclasses.dataclass(frozen=True)
    class Impostor:
        name: ClassVar[str] = "fifo"

        def init_aux(self, *sizes):
            return ()

        def select(self, mem, item, key): ...

        def update_aux(self, mem, slot, write, item): ...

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
