"""retain's retention as a TorchRL Writer (retain.integrations.torchrl): the storage follows
the retain memory slot for slot, FIFO retention holds what RoundRobinWriter holds, the state
survives dumps/loads and state_dict, bad data changes nothing, and the dual buffer mixes by β."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl", reason="the torchrl extra is not installed")

from tensordict import TensorDict  # noqa: E402
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer  # noqa: E402

from retain.integrations.torchrl import RetentionWriter, dual_buffer  # noqa: E402
from retain.memory.replay import ReplayMemory  # noqa: E402
from retain.memory.retention import FIFO, KDE, Reservoir  # noqa: E402

KDE4 = KDE(low=(-1.0,) * 4, high=(1.0,) * 4)


def items(n: int, start: int, drift: float = 0.0) -> TensorDict:
    """n items numbered from ``start``; observations drift by ``drift`` per item."""
    g = torch.Generator().manual_seed(start)
    centre = torch.clamp(-0.8 + drift * torch.arange(start, start + n)[:, None], -1.0, 1.0)
    observation = torch.clamp(centre + 0.1 * torch.randn(n, 3, generator=g), -1.0, 1.0)
    return TensorDict(
        {
            "observation": observation,
            "action": torch.rand(n, 1, generator=g) * 2 - 1,
            "next": TensorDict({"reward": torch.randn(n, 1, generator=g)}, [n]),
            "step": torch.arange(start, start + n),
        },
        [n],
    )


def buffer(retention, size: int = 40) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(size),
        writer=RetentionWriter(retention),
        batch_size=8,
        generator=torch.Generator().manual_seed(0),
    )


@pytest.mark.parametrize("retention", [KDE4, Reservoir()], ids=["kde", "reservoir"])
def test_the_storage_holds_what_the_retain_memory_retains(retention):
    rb = buffer(retention)
    reference = ReplayMemory(40, 3, 1, retention=retention, seed=0)
    written = 0
    for i in range(12):
        data = items(16, 16 * i)
        index = rb.extend(data)
        slots = reference.add_batch(
            data["observation"].numpy(), data["action"].numpy(),
            data["next", "reward"].numpy()[:, 0], data["observation"].numpy(),
        )  # fmt: skip
        last = {int(s): j for j, s in enumerate(slots) if s >= 0}
        want = np.full(16, -1)
        want[list(last.values())] = list(last)
        np.testing.assert_array_equal(index.numpy(), want)  # -1: dropped, or overwritten at once
        written += int((index >= 0).sum())
    stored = rb.storage[:40]
    np.testing.assert_array_equal(stored["observation"].numpy(), reference.states)
    assert len(rb) == 40 and rb._writer._write_count == written
    sample = rb.sample()
    assert sample["observation"].shape == (8, 3) and "step" in sample


def test_fifo_retention_holds_what_the_round_robin_writer_holds():
    ours = buffer(FIFO())
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(40), batch_size=8)
    for i in range(7):
        ours.extend(items(16, 16 * i))
        theirs.extend(items(16, 16 * i))
    np.testing.assert_array_equal(
        ours.storage[:40]["step"].numpy(), theirs.storage[:40]["step"].numpy()
    )


def test_kde_keeps_the_early_states_that_round_robin_forgets():
    kept = {}
    for name, retention in (("fifo", FIFO()), ("kde", KDE4)):
        rb = buffer(retention, 64)
        for i in range(40):
            rb.extend(items(16, 16 * i, drift=0.003))
        kept[name] = rb.storage[:64]["observation"][:, 0].numpy()
    assert kept["fifo"].min() > 0.5 and kept["kde"].min() < -0.5, kept
    health = rb._writer.memory.kernel_health  # the writer's memory's diagnostic
    assert 0.0 <= health.isolated <= 1.0 and health.neighbours > 0.0


def test_the_writer_state_survives_dumps_loads_and_state_dict(tmp_path):
    rb = buffer(KDE4)
    for i in range(5):
        rb.extend(items(16, 16 * i))
    rb.dumps(tmp_path / "rb")
    loaded = buffer(KDE4)
    loaded.loads(tmp_path / "rb")
    copied = RetentionWriter(KDE4)
    copied.load_state_dict(rb._writer.state_dict())
    for writer in (loaded._writer, copied):
        np.testing.assert_array_equal(writer.memory.states, rb._writer.memory.states)
        np.testing.assert_array_equal(writer.memory.densities, rb._writer.memory.densities)
        assert writer._write_count == rb._writer._write_count
    more = items(16, 1000)
    np.testing.assert_array_equal(rb.extend(more).numpy(), loaded.extend(more.clone()).numpy())
    np.testing.assert_array_equal(
        rb.storage[:40]["step"].numpy(), loaded.storage[:40]["step"].numpy()
    )


def test_bad_data_is_refused_and_changes_nothing():
    rb = buffer(KDE4)
    rb.extend(items(16, 0))
    before = (rb._writer.memory.states.copy(), rb.storage[:16]["step"].clone(), len(rb))
    bad = items(4, 100)
    bad["observation"][2, 1] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        rb.extend(bad)
    with pytest.raises(KeyError, match="'action'"):
        rb.extend(items(4, 100).exclude("action"))
    np.testing.assert_array_equal(rb._writer.memory.states, before[0])
    assert torch.equal(rb.storage[:16]["step"], before[1]) and len(rb) == before[2]
    with pytest.raises(ValueError, match="one dimension"):
        TensorDictReplayBuffer(storage=LazyTensorStorage(8, ndim=2), writer=RetentionWriter(KDE4))
    with pytest.raises(ValueError, match="beta"):
        dual_buffer(KDE4, 8, beta=2.0)


def test_the_dual_buffer_mixes_each_batch_by_beta():
    dual = dual_buffer(KDE4, 40, beta=0.25, seed=3)
    for i in range(6):
        dual.extend(items(16, 16 * i))
    sources = torch.cat([dual.sample(100)["source"] for _ in range(20)])
    assert abs(float(sources.float().mean()) - 0.25) < 0.03
    assert len(dual) == 40 and len(dual.retained) == 40
    again = dual_buffer(KDE4, 40, beta=0.25, seed=3)
    for i in range(6):
        again.extend(items(16, 16 * i))
    first = dual_buffer(KDE4, 40, beta=0.25, seed=3)
    for i in range(6):
        first.extend(items(16, 16 * i))
    assert torch.equal(first.sample(32)["step"], again.sample(32)["step"])  # the seed decides
    # each element's buffer is retain's mixture, drawn in order: the same sources as the core's
    from retain.memory.mixture import draw_sources

    assert torch.equal(
        first.sample(48)["source"],
        torch.as_tensor(draw_sources((40, 40), (0.75, 0.25), 3, 1, 48), dtype=torch.long),
    )
