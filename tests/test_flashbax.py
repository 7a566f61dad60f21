"""retain's retention as a flashbax buffer (retain.integrations.flashbax): the same calls as
flashbax's item buffer, the same contents for FIFO, jit and vmap over seeds, a traced β, TD
errors routed to their memory, and bad input refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

fbx = pytest.importorskip("flashbax", reason="the flashbax extra is not installed")

from retain.integrations.flashbax import (  # noqa: E402
    kernel_health,
    make_dual_buffer,
    make_retention_buffer,
    set_beta,
    update_td_errors,
)
from retain.memory.retention import FIFO, KDE, TDE  # noqa: E402
from retain.memory.sampling import Prioritized  # noqa: E402

EXAMPLE = {
    "obs": jnp.zeros(2),
    "action": jnp.zeros(1),
    "reward": jnp.zeros(()),
    "done": jnp.zeros((), bool),
    "step": jnp.zeros((), jnp.int32),
}
KDE3 = KDE(low=(-1.0,) * 3, high=(1.0,) * 3)


def _batches(n: int, size: int, drift: float = 0.0) -> list[dict]:
    """n batches of ``size`` items; the observations drift by ``drift`` per batch."""
    out = []
    for i in range(n):
        k = jax.random.split(jax.random.key(i), 3)
        centre = jnp.clip(-0.8 + drift * i, -1.0, 1.0)
        out.append(
            {
                "obs": jnp.clip(centre + 0.1 * jax.random.normal(k[0], (size, 2)), -1, 1),
                "action": jax.random.uniform(k[1], (size, 1), jnp.float32, -1.0, 1.0),
                "reward": jax.random.normal(k[2], (size,)),
                "done": jnp.zeros((size,), bool),
                "step": jnp.arange(i * size, (i + 1) * size, dtype=jnp.int32),
            }
        )
    return out


def test_with_fifo_it_holds_what_flashbaxs_item_buffer_holds():
    """The one-line swap: the same constructor arguments and calls; with FIFO retention the
    stored items equal flashbax's own buffer's, slot for slot, before and after it wraps."""
    theirs = fbx.make_item_buffer(
        max_length=40, min_length=8, sample_batch_size=16, add_batches=True
    )
    ours = make_retention_buffer(FIFO(), 40, 8, 16, add_batches=True)
    a, b = theirs.init(EXAMPLE), ours.init(EXAMPLE)
    add_a, add_b = jax.jit(theirs.add), jax.jit(ours.add)
    for i, batch in enumerate(_batches(7, 8)):
        a, b = add_a(a, batch), add_b(b, batch)
        assert bool(theirs.can_sample(a)) == bool(ours.can_sample(b)) == True  # noqa: E712
        if i in (3, 6):  # full at 40 items: batch 6 has overwritten the oldest 16
            size = int(b.memories[0].size)
            assert size == min(8 * (i + 1), 40)
            for name in EXAMPLE:
                np.testing.assert_array_equal(
                    a.experience[name][0, :size], b.memories[0].items[name][:size]
                )
    sample = jax.jit(ours.sample)(b, jax.random.key(0))
    assert jax.tree.map(jnp.shape, sample.experience) == jax.tree.map(
        jnp.shape, theirs.sample(a, jax.random.key(0)).experience
    )
    assert int(jnp.min(sample.experience["step"])) >= 16  # the 16 oldest are gone
    assert not bool(ours.can_sample(ours.init(EXAMPLE)))


def test_it_jits_and_vmaps_over_seeds_and_reproduces():
    buffer = make_retention_buffer(KDE3, 32, 8, 16, add_batches=True)
    keys = jax.random.split(jax.random.key(0), 3)

    @jax.jit
    def fill(keys):
        state = jax.vmap(lambda k: buffer.init(EXAMPLE, k))(keys)
        for batch in _batches(6, 8, drift=0.3):
            state = jax.vmap(buffer.add, in_axes=(0, None))(state, batch)
        return state, jax.vmap(buffer.sample)(state, jax.random.split(jax.random.key(1), 3))

    with jax.enable_x64(True):
        state, sample = fill(keys)
        again = fill(keys)[1]
    assert sample.experience["obs"].shape == (3, 16, 2)
    assert sample.experience["step"].dtype == jnp.int32
    np.testing.assert_array_equal(sample.experience["step"], again.experience["step"])
    assert not np.array_equal(sample.indices[0], sample.indices[1])  # each seed its own draws
    assert state.memories[0].size.shape == (3,) and (np.asarray(state.memories[0].size) == 32).all()


def test_kde_keeps_the_early_states_that_fifo_forgets():
    """Observations drift from -0.8 to +1 over the stream; once the buffers are full FIFO holds
    only the recent end, KDE still holds items from the start."""
    with jax.enable_x64(True):
        kept = {}
        for name, retention in (("fifo", FIFO()), ("kde", KDE3)):
            buffer = make_retention_buffer(retention, 64, 8, 8, add_batches=True)
            state = buffer.init(EXAMPLE)
            add = jax.jit(buffer.add)
            for batch in _batches(40, 16, drift=0.05):
                state = add(state, batch)
            kept[name] = np.asarray(state.memories[0].items["obs"][:, 0])
    assert kept["fifo"].min() > 0.5 and kept["kde"].min() < -0.5, kept


def test_kernel_health_of_the_dual_buffers_kde_memory_is_eq7s_on_its_items():
    from retain.memory.diagnostics import kernel_health as health_of

    buffer = make_dual_buffer(KDE3, 30, 8, 40, add_batches=True)
    with jax.enable_x64(True):
        state = buffer.init(EXAMPLE)
        for batch in _batches(8, 16, drift=0.05):
            state = jax.jit(buffer.add)(state, batch)
    items = state.memories[1].items
    x = np.concatenate([np.asarray(items["obs"]), np.asarray(items["action"])], axis=1)
    squared = ((x[:, None] - x[None]) ** 2).sum(-1)
    want = health_of(np.exp(-0.5 * KDE3.C * squared).mean(axis=1))
    got = kernel_health(state, KDE3)
    assert got.neighbours == pytest.approx(want.neighbours, rel=1e-5)
    assert got.isolated == want.isolated
    with pytest.raises(ValueError, match="keeps densities"):
        kernel_health(state, FIFO(), memory=0)


def test_the_dual_buffers_beta_is_traced_one_program_for_every_beta():
    buffer = make_dual_buffer(KDE3, 30, 8, 2000, add_batches=True)
    with jax.enable_x64(True):
        state = buffer.init(EXAMPLE)
        for batch in _batches(8, 16):
            state = jax.jit(buffer.add)(state, batch)

        @jax.jit
        def fraction_from_retention(state, beta, key):
            return jnp.mean(buffer.sample(set_beta(state, beta), key).source)

        for beta in (0.0, 0.25, 0.9):
            got = float(fraction_from_retention(state, beta, jax.random.key(1)))
            assert abs(got - beta) < 0.03, (beta, got)
        assert fraction_from_retention._cache_size() == 1
    assert state.memories[0].size == 30 and state.memories[1].size == 30
    assert state.memories[0].index.count == state.memories[1].index.count == 128


def test_td_errors_reach_the_memory_each_element_came_from():
    buffer = make_retention_buffer(TDE(), 16, 4, 8, add_batches=True, sampler=Prioritized())
    state = buffer.init(EXAMPLE)
    state = buffer.add(state, _batches(1, 16)[0])
    sample = buffer.sample(state, jax.random.key(0))
    state = update_td_errors(state, sample, jnp.full((8,), 0.5))
    td = np.asarray(state.memories[0].index.td_error)
    assert set(np.flatnonzero(np.isfinite(td))) == set(np.asarray(sample.indices))
    dual = make_dual_buffer(TDE(), 16, 4, 64, add_batches=True, beta=0.5)
    both = dual.add(dual.init(EXAMPLE), _batches(1, 16)[0])
    sample = dual.sample(both, jax.random.key(1))
    both = update_td_errors(both, sample, jnp.ones((64,)))
    for k in (0, 1):
        touched = set(np.flatnonzero(np.isfinite(np.asarray(both.memories[k].index.td_error))))
        assert touched == set(np.asarray(sample.indices)[np.asarray(sample.source) == k])


def test_bad_arguments_and_items_are_refused():
    with pytest.raises(ValueError, match="max_length"):
        make_retention_buffer(FIFO(), 0, 1, 1)
    with pytest.raises(ValueError, match="sample_batch_size"):
        make_retention_buffer(FIFO(), 8, 1, 0)
    with pytest.raises(ValueError, match="beta"):
        make_dual_buffer(KDE3, 8, 1, 4, beta=1.5)
    buffer = make_retention_buffer(FIFO(), 8, 1, 4, add_batches=True)
    state = buffer.init(EXAMPLE)
    bad = dict(_batches(1, 4)[0], step=jnp.zeros((4,), jnp.float32))
    with pytest.raises(
        ValueError, match=r"items\['step'\] has dtype float32, the memory stores int32"
    ):
        buffer.add(state, bad)
    with pytest.raises(ValueError, match="set_beta needs a dual buffer"):
        set_beta(state, 0.5)
