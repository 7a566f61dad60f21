"""A user's own policy: its mistakes are named when they are made, not found later."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import assert_same_snapshot, memory_snapshot
from retain.memory import (
    FIFO,
    ReplayMemory,
    RetentionPolicy,
    SamplingPolicy,
    Uniform,
    core,
    register_retention,
    register_sampling,
)


@dataclasses.dataclass(frozen=True)
class SlotNinetyNine(RetentionPolicy):
    """Overwrites slot 99, whatever the capacity."""

    name: ClassVar[str] = "slot-99"

    def select(self, mem, item, key):
        return jnp.asarray(99, jnp.int32), jnp.asarray(True)


@dataclasses.dataclass(frozen=True)
class OnePastTheEnd(RetentionPolicy):
    """Overwrites slot ``capacity``, the first one past the memory's end."""

    name: ClassVar[str] = "one-past-the-end"

    def select(self, mem, item, key):
        return jnp.asarray(mem.capacity, jnp.int32), jnp.asarray(True)


@dataclasses.dataclass(frozen=True)
class GrowingAux(SlotNinetyNine):
    """Counts writes in a state whose shape changes: (1,) in, (2,) out."""

    name: ClassVar[str] = "growing-aux"

    def init_aux(self, capacity, state_dim, action_dim):
        return jnp.zeros(1)

    def update_aux(self, mem, slot, write, item):
        return jnp.concatenate([mem.aux, jnp.ones(1)])


@dataclasses.dataclass(frozen=True)
class PythonBranch(SlotNinetyNine):
    """Branches in Python on the stored rewards."""

    name: ClassVar[str] = "python-branch"

    def select(self, mem, item, key):
        if mem.storage.reward[0] > item.reward:
            return jnp.asarray(0, jnp.int32), jnp.asarray(True)
        return jnp.asarray(1, jnp.int32), jnp.asarray(True)


def offer(mem: ReplayMemory, reward: float) -> int:
    return mem.add(np.zeros(2), np.zeros(3), reward, np.zeros(2))


def test_a_slot_outside_the_memory_is_refused_naming_the_policy_and_changes_nothing():
    # before: add returned 99 and the experience landed in slot 1 of a 2-slot memory
    mem = ReplayMemory(2, 2, 3, retention=SlotNinetyNine(), seed=0)
    offer(mem, -1.0), offer(mem, -2.0)  # filling: the next free slot, select not used
    before = memory_snapshot(mem)
    with pytest.raises(
        ValueError,
        match=r"SlotNinetyNine \('slot-99', module (tests\.)?test_user_policies\) selected "
        r"slot 99 of a 2-slot",
    ):
        offer(mem, -3.0)
    assert_same_snapshot(memory_snapshot(mem), before)
    with pytest.raises(ValueError, match="selected slot 99"):
        mem.add_batch(np.zeros((3, 2)), np.zeros((3, 3)), np.zeros(3), np.zeros((3, 2)))
    assert_same_snapshot(memory_snapshot(mem), before)
    assert sorted(mem.rewards) == [-2.0, -1.0]


@dataclasses.dataclass(frozen=True)
class NamelessSlotNinetyNine(RetentionPolicy):
    """SlotNinetyNine without a ``name`` (never registered): named by its class."""

    def select(self, mem, item, key):
        return jnp.asarray(99, jnp.int32), jnp.asarray(True)


def test_a_policy_without_a_name_is_named_by_its_class_and_module():
    mem = ReplayMemory(2, 2, 3, retention=NamelessSlotNinetyNine(), seed=0)
    offer(mem, -1.0), offer(mem, -2.0)
    with pytest.raises(
        ValueError,
        match=r"policy NamelessSlotNinetyNine \('NamelessSlotNinetyNine', module "
        r"(tests\.)?test_user_policies\) selected slot 99",
    ):
        offer(mem, -3.0)


def test_the_engines_debug_mode_catches_a_slot_outside_the_memory(monkeypatch):
    policy = SlotNinetyNine()
    mem = core.init(policy, 2, 2, 3)
    items = core.as_experience(np.zeros((3, 2)), np.zeros((3, 3)), np.zeros(3), np.zeros((3, 2)))
    add = jax.jit(lambda m, key: core.add(policy, m, items, key))
    _, slots = add(mem, jax.random.key(0))  # the default: not checked, no cost
    assert int(slots[-1]) == 99
    monkeypatch.setenv(core.CHECK_POLICIES, "1")
    vmapped = jax.jit(jax.vmap(lambda m, key: core.add(policy, m, items, key)))
    keys = jax.random.split(jax.random.key(0), 4)
    with pytest.raises(Exception, match=r"SlotNinetyNine.*selected slot 99 of a 2-slot"):
        jax.block_until_ready(vmapped(jax.tree.map(lambda x: jnp.stack([x] * 4), mem), keys))
    # the first slot past the end as well (the bound is exclusive)
    edge = OnePastTheEnd()
    at_edge = jax.jit(lambda m, key: core.add(edge, m, items, key))
    with pytest.raises(Exception, match=r"OnePastTheEnd.*selected slot 2 of a 2-slot"):
        jax.block_until_ready(at_edge(core.init(edge, 2, 2, 3), keys[0]))
    # a built-in policy is never checked (its slots are tested)
    fifo = jax.jit(lambda m, key: core.add(FIFO(), m, items, key))
    assert "callback" not in str(jax.make_jaxpr(fifo)(core.init(FIFO(), 2, 2, 3), keys[0]))


def test_a_state_that_changes_shape_is_refused_when_traced_not_when_loaded():
    # before: accepted; save worked, and load failed later ("does not match the memory its
    # header describes")
    with pytest.raises(TypeError, match=r"GrowingAux \('growing-aux'.*update_aux must return"):
        offer(ReplayMemory(2, 2, 3, retention=GrowingAux(), seed=0), -1.0)


@dataclasses.dataclass(frozen=True)
class GrowingRefresh(SlotNinetyNine):
    """Keeps a counter whose refresh returns it with another shape: (1,) in, (2,) out."""

    name: ClassVar[str] = "growing-refresh"
    refresh_period: ClassVar[int] = 1

    def init_aux(self, capacity, state_dim, action_dim):
        return jnp.zeros(1)

    def refresh(self, mem):
        return jnp.concatenate([mem.aux, jnp.ones(1)])


def test_a_refresh_that_changes_the_state_is_refused_naming_the_policy_and_the_method():
    # found by the mutation pass: no test named the policy or the method of a bad refresh
    memory = ReplayMemory(2, 2, 3, retention=GrowingRefresh(), seed=0)
    with pytest.raises(TypeError, match=r"GrowingRefresh \('growing-refresh'.*refresh must return"):
        offer(memory, -1.0)


def test_a_python_branch_on_a_traced_value_gets_the_policy_named_and_the_way_out():
    mem = ReplayMemory(2, 2, 3, retention=PythonBranch(), seed=0)
    with pytest.raises(
        TypeError, match=r"PythonBranch.*select branched in Python.*jnp\.where"
    ) as error:
        offer(mem, -1.0)
    assert isinstance(error.value.__cause__, jax.errors.TracerBoolConversionError)


# ------------------------------------------------------------ a result holding one's own policy

OLDEST_HALF = '''
import dataclasses
import hashlib
import json
from typing import ClassVar

import jax.numpy as jnp

from retain.memory import RetentionPolicy, register_retention


@register_retention
@dataclasses.dataclass(frozen=True)
class OldestHalf(RetentionPolicy):
    """Once full, overwrite only the first half of the slots, in turn."""

    name: ClassVar[str] = "oldest-half"

    def select(self, mem, item, key):
        return (mem.count % (mem.capacity // 2)).astype(jnp.int32), jnp.asarray(True)
'''

WRITE_RESULT = """
import sys
import numpy as np
import own_policies.oldest_half as own
from retain.engine import TrainConfig, write_result
from retain.engine.results import RunResult
from retain.memory import MemoryLayout, MemorySpec

layout = MemoryLayout((MemorySpec(own.OldestHalf(), 100),))
config = TrainConfig(memory="custom", memories=layout, trials=2, episodes=4, eval_every=2, steps=20)
curves = np.linspace(-2.0, -1.0, 6, dtype=np.float32).reshape(2, 3)
result = RunResult(config, curves, curves, np.zeros((2, 4), np.float32), seconds=1.0)
write_result(result, sys.argv[1])
"""


def _package(root, declared: bool):
    """own_policies (a test-only package) under ``root``; ``declared``: with the dist-info of
    an installed package declaring it in the retain.policies entry-point group."""
    (root / "own_policies").mkdir(parents=True)
    (root / "own_policies" / "__init__.py").write_text("")
    (root / "own_policies" / "oldest_half.py").write_text(OLDEST_HALF)
    if declared:
        info = root / "own_policies-0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: own-policies\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text(
            "[retain.policies]\noldest-half = own_policies.oldest_half\n"
        )
    return root


def _retain(args, path, cwd):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(path), "RETAIN_COMPILE_CACHE": "off"}
    code = "import sys; from retain.cli import main; main(sys.argv[1:])"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=cwd
    )


def test_a_result_holding_ones_own_policy_is_read_after_an_import_never_called_damaged(
    tmp_path,
):
    import os
    import subprocess
    import sys

    plain = _package(tmp_path / "plain", declared=False)
    env = {**os.environ, "PYTHONPATH": str(plain)}
    written = subprocess.run(
        [sys.executable, "-c", WRITE_RESULT, str(tmp_path / "run")], env=env, capture_output=True
    )
    assert written.returncode == 0, written.stderr
    config = (tmp_path / "run" / "config.json").read_text()
    assert '"module": "own_policies.oldest_half"' in config  # where the policy comes from

    # a new process that never imported the module: the message says what to do
    refused = _retain(["export", str(tmp_path / "run")], tmp_path / "elsewhere", tmp_path)
    assert refused.returncode == 2
    assert "damaged" not in refused.stderr
    assert "unknown retention policy 'oldest-half'" in refused.stderr
    assert "pass `--import own_policies.oldest_half`" in refused.stderr

    # --import MODULE reads it; so does an installed package that declares the module
    imported = _retain(
        ["export", str(tmp_path / "run"), "--import", "own_policies.oldest_half"], plain, tmp_path
    )
    assert imported.returncode == 0, imported.stderr
    declared = _package(tmp_path / "declared", declared=True)
    (tmp_path / "run" / "metrics.csv").unlink()
    by_entry_point = _retain(["export", str(tmp_path / "run")], declared, tmp_path)
    assert by_entry_point.returncode == 0, by_entry_point.stderr
    assert (tmp_path / "run" / "metrics.csv").read_text().count("\n") > 12
    bad = _retain(["export", str(tmp_path / "run"), "--import", "no_such_module"], plain, tmp_path)
    assert bad.returncode == 2 and "--import no_such_module: No module named" in bad.stderr
    # retain verify imports them too, before it reads the jobs
    bad = _retain(["verify", str(tmp_path / "run"), "--import", "no_such_module"], plain, tmp_path)
    assert bad.returncode == 2 and "--import no_such_module: No module named" in bad.stderr


# ------------------------------- optional members: declared by the protocols, no edit to retain

#: What the engine's draws of :class:`ProgressRecorder` were given, in order.
PROGRESS_SEEN: list[float] = []


@register_sampling
@dataclasses.dataclass(frozen=True)
class ProgressAsWeight(SamplingPolicy):
    """Uniform slots, each weight the training progress ``draw`` was given (it anneals)."""

    name: ClassVar[str] = "progress-as-weight"
    anneals: ClassVar[bool] = True

    def draw(self, mem, key, batch_size, progress=0.0):
        indices, _ = Uniform().draw(mem, key, batch_size)
        return indices, jnp.full((batch_size,), progress, jnp.float32)


@register_sampling
@dataclasses.dataclass(frozen=True)
class ProgressRecorder(ProgressAsWeight):
    """As ProgressAsWeight, and records each progress it is given (a host callback)."""

    name: ClassVar[str] = "progress-recorder"

    def draw(self, mem, key, batch_size, progress=0.0):
        jax.debug.callback(lambda p: PROGRESS_SEEN.append(float(p)), progress)
        return super().draw(mem, key, batch_size, progress)


@register_retention
@dataclasses.dataclass(frozen=True)
class CostlyFIFO(RetentionPolicy):
    """FIFO whose writes the scheduler is told cost 7 mini-batch rows per slot."""

    name: ClassVar[str] = "costly-fifo"

    def select(self, mem, item, key):
        return FIFO().select(mem, item, key)

    def insert_cost(self, capacity):
        return 7.0 * capacity


@register_retention
@dataclasses.dataclass(frozen=True)
class NeedsAField(RetentionPolicy):
    """Overwrites a slot that has no default: no name alone describes it."""

    slot: int
    name: ClassVar[str] = "needs-a-field"

    def select(self, mem, item, key):
        return jnp.asarray(self.slot, jnp.int32), jnp.asarray(True)


def test_a_users_annealing_sampler_receives_the_training_progress_everywhere():
    from retain.memory import MixtureMemory, sampling

    memory = ReplayMemory(8, 2, 3, sampling=ProgressAsWeight(), seed=0)
    for reward in range(5):
        offer(memory, float(reward))
    np.testing.assert_array_equal(memory.sample(4, progress=0.3).weights, np.full(4, 0.3, "f"))
    other = ReplayMemory(8, 2, 3, seed=1)
    offer(other, 0.0)
    mixed = MixtureMemory([memory, other], probabilities=[0.5, 0.5], seed=2)
    batch = mixed.sample(64, progress=0.6)
    np.testing.assert_array_equal(batch.weights[batch.source == 0], np.float32(0.6))
    np.testing.assert_array_equal(batch.weights[batch.source == 1], 1.0)
    assert (batch.source == 0).any() and (batch.source == 1).any()
    mem = memory.memory_state
    _, _, weights = sampling.plan_episode(
        [mem], [ProgressAsWeight()], jnp.ones(1), jax.random.key(0), 3, 4, jnp.float32(0.9)
    )
    np.testing.assert_allclose(weights, 0.9)


def test_the_engine_gives_a_users_sampler_the_progress_of_each_episode_by_its_name():
    from retain.engine import TrainConfig, run
    from retain.engine.config import DDPGConfig

    config = TrainConfig(
        sampling="progress-recorder",  # a registered sampler's name, no edit to config.py
        trials=1,
        episodes=3,
        eval_every=1,
        steps=10,
        ddpg=DDPGConfig(updates_per_episode=2),
    )
    assert config.layout.memories[0].sampler == ProgressRecorder()
    PROGRESS_SEEN.clear()
    run(config, progress=False)
    assert sorted(set(PROGRESS_SEEN)) == [0.0, 0.5, 1.0]  # episode / (episodes - 1)


def test_a_users_retention_is_costed_by_its_hook_and_named_on_the_command_line():
    from retain import cli
    from retain.engine import TrainConfig
    from retain.engine.driver import relative_cost

    fifo, costly = TrainConfig(memory="fifo"), TrainConfig(memory="costly-fifo")
    assert costly.layout.memories[0].retention == CostlyFIFO()
    extra = relative_cost(costly) - relative_cost(fifo)
    assert extra == fifo.episodes * fifo.steps * 7.0 * fifo.capacity
    command = cli._parse(["train", "--memory", "costly-fifo", "--capacity", "300"])
    assert cli.train_config(command).layout.memories[0].capacity == 300
    with pytest.raises(ValueError, match=r"unknown memory kind 'costly-lifo'.*--import"):
        TrainConfig(memory="costly-lifo")
    with pytest.raises(
        ValueError,
        match=r"bad fields for retention policy 'needs-a-field'.*"
        r"'slot'.*goes in a MemoryLayout",
    ):
        _ = TrainConfig(memory="needs-a-field").layout


def test_a_config_naming_an_unimported_policy_as_its_memory_says_import_not_damaged(tmp_path):
    """A result whose memory is a registered policy's name, read where nothing registers it."""
    from retain.engine import TrainConfig, read_result, write_result
    from retain.engine.results import RunResult
    from retain.memory.policy import UnknownPolicyError

    data = TrainConfig().to_dict()
    name = "never-registered-anywhere"
    for field, kind in (("memory", "retention"), ("sampling", "sampling")):
        with pytest.raises(UnknownPolicyError, match=rf"unknown {kind} policy '{name}'"):
            TrainConfig.require_known_policies({**data, field: name})
    # a typo in a config given directly stays a bad value, with the closest known name
    with pytest.raises(ValueError, match=r"unknown memory kind 'dula' \(did you mean 'dual'"):
        TrainConfig.from_dict({**data, "memory": "dula"})
    config = TrainConfig(trials=1, episodes=2, eval_every=1, steps=10)
    zeros = np.zeros((1, 3), np.float32)
    out = write_result(RunResult(config, zeros, zeros, np.zeros((1, 2)), 1.0), tmp_path / "run")
    held = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**held, "memory": name}))
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"]["config.json"] = hashlib.sha256(
        (out / "config.json").read_bytes()
    ).hexdigest()
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(UnknownPolicyError, match="is fine, but holds an unknown retention") as err:
        read_result(out)
    assert "damaged" not in str(err.value) and "--import MODULE" in str(err.value)
