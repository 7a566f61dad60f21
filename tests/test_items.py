"""Memories of items of any structure (retain.memory.items): retention picks the same slots as
the six-field memory given the same views, items keep their structure and dtypes through add,
sample, save and load, and bad input is refused with the field named, changing nothing."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.memory import core, items
from retain.memory.retention import FIFO, KDE, TDE, Reservoir
from retain.memory.sampling import Prioritized, Uniform
from retain.memory.storage import Experience

#: One item: a dict observation, an image, a done flag and a log-probability beside the
#: transition's own fields.
EXAMPLE = {
    "obs": {"position": jnp.zeros(2), "velocity": jnp.zeros(1)},
    "action": jnp.zeros(1),
    "reward": jnp.zeros(()),
    "done": jnp.zeros((), bool),
    "log_prob": jnp.zeros(()),
    "image": jnp.zeros((3, 3), jnp.uint8),
}
BOX = KDE(low=(-1.0,) * 4, high=(1.0,) * 4, C=10.0)


def _batch(key: jax.Array, n: int) -> dict:
    """n random items of EXAMPLE's structure (leaves (n, ...)); images number their item."""
    k = jax.random.split(key, 5)
    return {
        "obs": {
            "position": jax.random.uniform(k[0], (n, 2), jnp.float32, -1.0, 1.0),
            "velocity": jax.random.uniform(k[1], (n, 1), jnp.float32, -1.0, 1.0),
        },
        "action": jax.random.uniform(k[2], (n, 1), jnp.float32, -1.0, 1.0),
        "reward": jax.random.normal(k[3], (n,), jnp.float32),
        "done": jax.random.bernoulli(k[4], 0.1, (n,)),
        "log_prob": -jnp.arange(n, dtype=jnp.float32),
        "image": jnp.broadcast_to(jnp.arange(n, dtype=jnp.uint8)[:, None, None], (n, 3, 3)),
    }


def _views(batch: dict) -> Experience:
    """The six-field experiences a core memory stores for ``batch`` (transition_view's fields)."""
    n = batch["reward"].shape[0]
    state = jnp.concatenate([batch["obs"]["position"], batch["obs"]["velocity"]], axis=1)
    return core.as_experience(
        state, batch["action"], batch["reward"], jnp.zeros((n, 0)), batch["done"]
    )


@pytest.mark.parametrize("retention", [FIFO(), BOX, Reservoir(), TDE()], ids=lambda r: r.name)
def test_retention_picks_the_slots_the_six_field_memory_picks_and_items_follow(retention):
    """Offered the same views (and keys), an item memory writes exactly the slots a core
    memory writes, and the item in each slot is the one written there last."""
    with jax.enable_x64(True):
        batch = _batch(jax.random.key(0), 300)
        key = jax.random.key(1)
        mem = items.init(retention, 64, EXAMPLE)
        mem, slots = jax.jit(lambda m, b: items.add(retention, m, b, key))(mem, batch)
        reference = core.init(retention, 64, 3, 1)
        views = _views(batch)
        reference = reference._replace(
            storage=reference.storage._replace(next_state=jnp.zeros((64, 0)))
        )
        reference, want = jax.jit(lambda m, e: core.add(retention, m, e, key))(reference, views)
        np.testing.assert_array_equal(slots, want)
        np.testing.assert_array_equal(mem.index.storage.state, reference.storage.state)
        last = {int(s): i for i, s in enumerate(np.asarray(slots)) if s >= 0}
        for slot, i in last.items():
            assert int(mem.items["image"][slot, 0, 0]) == i % 256
            assert float(mem.items["log_prob"][slot]) == -i
        assert int(mem.size) == 64 and int(mem.index.count) == 300


def test_items_keep_their_structure_and_dtypes_through_sample_save_and_load(tmp_path):
    with jax.enable_x64(True):
        mem = items.init(BOX, 40, EXAMPLE)
        mem, _ = items.add(BOX, mem, _batch(jax.random.key(0), 100), jax.random.key(1))
        drawn = jax.jit(lambda m, k: items.sample(m, Uniform(), k, 16))(mem, jax.random.key(2))
        assert jax.tree.structure(drawn.items) == jax.tree.structure(EXAMPLE)
        for got, want in zip(jax.tree.leaves(drawn.items), jax.tree.leaves(EXAMPLE), strict=True):
            assert got.shape == (16, *want.shape) and got.dtype == want.dtype
        np.testing.assert_array_equal(drawn.items["image"], mem.items["image"][drawn.indices])
        np.testing.assert_array_equal(drawn.items["done"], mem.items["done"][drawn.indices])
        path = tmp_path / "items.npz"
        items.save(path, mem)
        loaded = items.load(path, items.init(BOX, 40, EXAMPLE))
        for got, want in zip(jax.tree.leaves(loaded), jax.tree.leaves(mem), strict=True):
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
        # the loaded memory goes on exactly as the saved one
        more = _batch(jax.random.key(3), 20)
        a = items.add(BOX, mem, more, jax.random.key(4))[1]
        np.testing.assert_array_equal(a, items.add(BOX, loaded, more, jax.random.key(4))[1])
        # a file of another structure is refused, naming the field that differs
        other = dict(EXAMPLE, image=jnp.zeros((3, 3), jnp.float32))
        with pytest.raises(
            ValueError,
            match=r"field \['image'\] is \(3, 3\) uint8, the memory holds \['image'\] \(3, 3\) "
            "float32",
        ):
            items.load(path, items.init(BOX, 40, other))
        with pytest.raises(ValueError, match=r"the memory holds \['extra'\]"):
            items.load(path, items.init(BOX, 40, dict(EXAMPLE, extra=jnp.zeros(()))))
        with pytest.raises(ValueError, match="40 slots, not 41"):
            items.load(path, items.init(BOX, 41, EXAMPLE))


def test_bad_items_are_refused_naming_the_field_and_change_nothing():
    mem = items.init(FIFO(), 8, EXAMPLE)
    before = [np.asarray(x) for x in jax.tree.leaves(mem)]
    good = _batch(jax.random.key(0), 4)
    cases = [
        (
            dict(good, image=good["image"].astype(jnp.float32)),
            r"items\['image'\] has dtype float32",
        ),
        (dict(good, action=jnp.zeros((4, 2))), r"items\['action'\] has shape \(4, 2\)"),
        ({k: v for k, v in good.items() if k != "log_prob"}, "structure"),
        (dict(good, reward=jnp.zeros((3,))), "mix one item and batches"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            items.add(FIFO(), mem, bad, jax.random.key(0))
    for got, want in zip(jax.tree.leaves(mem), before, strict=True):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="no field named any of action, actions"):
        items.init(FIFO(), 8, {"obs": jnp.zeros(2)})
    with pytest.raises(
        ValueError,
        match=r"KDE has 3 bounds but the memory has state_dim \+ action_dim = 3 \+ 1 = 4",
    ):
        items.init(KDE(low=(-1.0,) * 3, high=(1.0,) * 3), 8, EXAMPLE)
    with pytest.raises(ValueError, match="capacity"):
        items.init(FIFO(), 0, EXAMPLE)


def test_one_item_a_custom_view_and_prioritized_td_errors():
    """One item without a batch axis is added as one; a view of one's own (features from a
    field the default does not read) feeds KDE; TD errors steer prioritized draws."""

    def view(item):
        return Experience(
            state=item["features"],
            action=jnp.zeros((0,)),
            reward=jnp.zeros(()),
            next_state=jnp.zeros((0,)),
            terminated=jnp.zeros((), bool),
            exploration=jnp.zeros(()),
        )

    example = {"features": jnp.zeros(2), "payload": jnp.zeros(5, jnp.int32)}
    kde = KDE(low=(0.0, 0.0), high=(1.0, 1.0))
    with jax.enable_x64(True):
        mem = items.init(kde, 4, example, view)
        for i in range(6):
            one = {
                "features": jnp.full(2, i / 6, jnp.float32),
                "payload": jnp.full(5, i, jnp.int32),
            }
            mem, slot = items.add(kde, mem, one, jax.random.key(i), view)
            assert slot.shape == ()
        assert int(mem.size) == 4 and int(mem.index.count) == 6
        np.testing.assert_array_equal(
            mem.items["payload"][:, 0], np.asarray(mem.index.storage.state[:, 0] * 6).round()
        )
        mem = items.update_td_errors(mem, jnp.arange(4), jnp.asarray([0.0, 0.0, 5.0, 0.0]))
        drawn = items.sample(mem, Prioritized(alpha=1.0, beta=0.0), jax.random.key(9), 64)
        assert set(np.asarray(drawn.indices)) <= {2}  # only slot 2 has a nonzero priority


def test_mixture_draws_each_memory_with_its_probability_and_refuses_other_structures():
    with jax.enable_x64(True):
        batch = _batch(jax.random.key(0), 50)
        fifo = items.add(FIFO(), items.init(FIFO(), 50, EXAMPLE), batch, jax.random.key(1))[0]
        kde = items.add(BOX, items.init(BOX, 20, EXAMPLE), batch, jax.random.key(2))[0]
        draw = jax.jit(
            lambda p, k: items.sample_mixture((fifo, kde), (Uniform(), Uniform()), p, k, 4000)
        )
        drawn = draw(jnp.asarray([0.75, 0.25]), jax.random.key(3))
        assert abs(float(np.mean(drawn.source)) - 0.25) < 0.03
        chosen = np.asarray(drawn.items["log_prob"])
        from_kde = np.asarray(drawn.source) == 1
        np.testing.assert_array_equal(
            chosen[from_kde], np.asarray(kde.items["log_prob"])[np.asarray(drawn.indices)[from_kde]]
        )
        other = items.init(FIFO(), 10, dict(EXAMPLE, log_prob=jnp.zeros((2,))))
        with pytest.raises(ValueError, match=r"memory 1 holds items\[.log_prob.\] \(2,\)"):
            items.sample_mixture(
                (fifo, other),
                (Uniform(), Uniform()),
                jnp.asarray([0.5, 0.5]),
                jax.random.key(0),
                8,
            )
