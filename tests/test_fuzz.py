"""Bad input, generated: every case gets a clear ValueError/TypeError (CLI: exit 2), and the
object it was given to is exactly as it was. The number of cases tried is printed at the end of
the test session (see conftest.py)."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import FUZZ_CASES, assert_same_snapshot, memory_snapshot
from retain import FIFO, KDE, TDE, MagmanEnv, MixtureMemory, Prioritized, ReplayMemory, Reservoir
from retain.engine.config import TrainConfig, memory_names, sampling_names
from retain.envs import MagmanParams, MagmanVectorEnv

FUZZ = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# ----------------------------------------------------------------------------- strategies

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
shapes = st.lists(st.integers(0, 4), min_size=0, max_size=3).map(tuple)


def wrong_shape(shape: tuple[int, ...]):
    return shapes.filter(lambda s: s != shape).flatmap(
        lambda s: st.builds(lambda v: np.full(s, v), finite)
    )


def non_finite(shape: tuple[int, ...], float32: bool = True):
    """NaN or ±inf somewhere; with ``float32``, also 1e39 (finite in float64, inf in float32)."""
    bad = [math.nan, math.inf, -math.inf] + ([1e39] if float32 else [])
    if not shape:
        return st.sampled_from(bad)
    size = int(np.prod(shape))

    def poison(values, where, bad):
        array = np.asarray(values, dtype=np.float64).reshape(shape)
        array.flat[where % size] = bad
        return array

    return st.builds(
        poison,
        st.lists(finite, min_size=size, max_size=size),
        st.integers(0, 10**6),
        st.sampled_from(bad),
    )


def wrong_dtype(shape: tuple[int, ...]):
    return st.sampled_from(
        [
            np.full(shape, "a"),
            np.full(shape, 1 + 2j),
            np.full(shape, None, dtype=object),
            np.full(shape, np.datetime64("2026-01-01")),
        ]
    )


junk = st.sampled_from([None, "abc", {}, {"a": 1}, [[1.0], [2.0, 3.0]], object(), b"\x00", ...])


def bad_array(shape: tuple[int, ...], float32: bool = True):
    return st.one_of(wrong_shape(shape), non_finite(shape, float32), wrong_dtype(shape), junk)


bad_count = st.one_of(
    st.integers(max_value=0),
    st.sampled_from([1.5, "3", None, True, False, math.nan, [3], np.float64(2.0)]),
)

# ----------------------------------------------------------------------------- snapshots


def assert_same_memory(memory: ReplayMemory, before: dict) -> None:
    assert_same_snapshot(before, memory_snapshot(memory))


def filled_memory(retention=None, sampling=None) -> ReplayMemory:
    low, high = (-1.0, -1.0, 0.0), (1.0, 1.0, 1.0)
    retention = KDE(low, high) if retention is None else retention
    memory = ReplayMemory(4, 2, 1, retention=retention, sampling=sampling, seed=0)
    for t in range(6):  # full, and past it
        memory.add([t / 10, 0.0], [0.5], -1.0, [t / 10, 0.1])
    return memory


def env_snapshot(env) -> tuple:
    return (env._state.copy(), env._steps, env.last_action.copy())


# ----------------------------------------------------------------------------- environment


@FUZZ
@given(action=st.one_of(bad_array((3,), False), st.floats(0.61, 1e6), st.floats(-1e6, -1e-9)))
def test_env_step_refuses_bad_actions(action):
    FUZZ_CASES["MagmanEnv.step"] += 1
    env = MagmanEnv()
    env.reset()
    env.step(np.full(3, 0.2))
    before = env_snapshot(env)
    if isinstance(action, float):  # out of range in one coil
        action = np.array([0.1, action, 0.1])
    with pytest.raises((ValueError, TypeError)):
        env.step(action)
    after = env_snapshot(env)
    np.testing.assert_array_equal(after[0], before[0])
    assert after[1] == before[1]
    np.testing.assert_array_equal(after[2], before[2])


@FUZZ
@given(
    options=st.one_of(
        st.builds(lambda s: {"state": s}, bad_array((2,), False).filter(lambda s: s is not None)),
        st.builds(lambda y: {"state": (y, 0.0)}, st.floats(0.2, 1e6) | st.floats(-1e6, -0.1)),
        st.dictionaries(st.text(min_size=1).filter(lambda k: k != "state"), finite, min_size=1),
        st.sampled_from(["state", 3, [("state", (0, 0))]]),
    )
)
def test_env_reset_refuses_bad_options(options):
    FUZZ_CASES["MagmanEnv.reset"] += 1
    env = MagmanEnv()
    env.reset()
    env.step(np.full(3, 0.2))
    before = env_snapshot(env)
    with pytest.raises((ValueError, TypeError)):
        env.reset(options=options)
    after = env_snapshot(env)
    np.testing.assert_array_equal(after[0], before[0])
    assert after[1] == before[1]


PHYSICS = sorted(f.name for f in dataclasses.fields(MagmanParams))


@FUZZ
@given(
    kwargs=st.one_of(
        st.builds(lambda v: {"n_coils": v}, bad_count | st.integers(5, 100)),
        st.builds(lambda v: {"substeps": v}, bad_count),
        st.builds(lambda v: {"max_steps": v}, bad_count.filter(lambda v: v is not None)),
        st.builds(lambda v: {"render_mode": v}, st.text().filter(lambda t: t != "rgb_array")),
        st.builds(  # fields that must be > 0
            lambda name, v: {name: v},
            st.sampled_from(["mass", "c2", "dt", "u_max", "v_max", "coil_spacing"]),
            st.sampled_from([math.nan, math.inf, -1.0, 0.0, "heavy", None]),
        ),
        st.builds(  # any physics field: a non-number
            lambda name, v: {name: v},
            st.sampled_from(PHYSICS).filter(lambda n: n not in ("n_coils", "substeps")),
            st.sampled_from([math.nan, -math.inf, "heavy", None, [1.0]]),
        ),
        st.builds(
            lambda k: {k: 1.0},
            st.text(min_size=1).filter(
                lambda k: k.isidentifier() and k not in PHYSICS and k not in ("max_steps",)
            ),
        ),
        st.just({"y_min": 0.2}),  # y_min >= y_max
    )
)
def test_env_constructor_refuses_bad_parameters(kwargs):
    FUZZ_CASES["MagmanEnv(...)"] += 1
    with pytest.raises((ValueError, TypeError)):
        MagmanEnv(**kwargs)


@FUZZ
@given(actions=st.one_of(bad_array((3, 3), False), st.floats(0.61, 10.0)))
def test_vector_env_step_refuses_bad_actions(actions):
    FUZZ_CASES["MagmanVectorEnv.step"] += 1
    envs = MagmanVectorEnv(num_envs=3)
    envs.reset()
    reference = MagmanVectorEnv(num_envs=3)
    reference.reset()
    if isinstance(actions, float):
        actions = np.full((3, 3), actions)
    with pytest.raises((ValueError, TypeError)):
        envs.step(actions)
    good = np.full((3, 3), 0.3)
    np.testing.assert_array_equal(envs.step(good)[0], reference.step(good)[0])


# ----------------------------------------------------------------------------- memories

FIELDS = {"state": (2,), "action": (1,), "reward": (), "next_state": (2,)}


@FUZZ
@given(
    field=st.sampled_from([*FIELDS, "terminated"]),
    data=st.data(),
    retention=st.sampled_from([None, FIFO(), TDE(), Reservoir()]),
)
def test_memory_add_refuses_bad_experiences_and_changes_nothing(field, data, retention):
    FUZZ_CASES["ReplayMemory.add"] += 1
    memory = filled_memory(retention)
    before = memory_snapshot(memory)
    good = {"state": [0.0, 0.0], "action": [0.5], "reward": -1.0, "next_state": [0.0, 0.1]}
    if field == "terminated":
        bad = data.draw(st.one_of(wrong_dtype(()), st.sampled_from([2, -1, 0.5, [True, False]])))
    else:
        bad = data.draw(bad_array(FIELDS[field]))
    with pytest.raises((ValueError, TypeError)):
        memory.add(**{**good, field: bad})
    assert_same_memory(memory, before)


@FUZZ
@given(
    batch=st.integers(0, 5),
    field=st.sampled_from([*FIELDS, "terminated"]),
    data=st.data(),
)
def test_memory_add_batch_refuses_bad_batches_and_changes_nothing(batch, field, data):
    FUZZ_CASES["ReplayMemory.add_batch"] += 1
    memory = filled_memory()
    before = memory_snapshot(memory)
    b = max(batch, 1)
    good = {
        "states": np.zeros((b, 2)),
        "actions": np.zeros((b, 1)),
        "rewards": np.zeros(b),
        "next_states": np.zeros((b, 2)),
        "terminated": np.zeros(b, bool),
    }
    name = {"state": "states", "action": "actions", "reward": "rewards"}.get(field, field)
    name = "next_states" if field == "next_state" else name
    if batch == 0:  # empty batches are bad input too
        good = {k: v[:0] for k, v in good.items()}
    else:
        shape = good[name].shape
        bad = data.draw(
            bad_array(shape) if name != "terminated" else st.sampled_from([np.full(shape, 2)])
        )
        good[name] = bad
    with pytest.raises((ValueError, TypeError)):
        memory.add_batch(**good)
    assert_same_memory(memory, before)


@FUZZ
@given(
    call=st.sampled_from(["sample", "update_td_errors_indices", "update_td_errors_values"]),
    data=st.data(),
)
def test_memory_sample_and_td_updates_refuse_bad_input(call, data):
    FUZZ_CASES["ReplayMemory.sample/update_td_errors"] += 1
    memory = filled_memory(TDE(), Prioritized(0.6, 0.4))
    before = memory_snapshot(memory)
    with pytest.raises((ValueError, TypeError)):
        if call == "sample":
            memory.sample(data.draw(bad_count))
        elif call == "update_td_errors_indices":
            indices = data.draw(
                st.one_of(
                    st.lists(st.integers(4, 10**6) | st.integers(max_value=-1), min_size=1).map(
                        np.array
                    ),
                    st.just(np.array([0.5, 1.0])),
                    st.just(np.zeros((2, 2), int)),
                    junk,
                )
            )
            memory.update_td_errors(indices, np.ones(np.shape(indices) or (1,)))
        else:
            memory.update_td_errors(np.array([0, 1]), data.draw(bad_array((2,))))
    assert_same_memory(memory, before)


@FUZZ
@given(
    kwargs=st.one_of(
        st.builds(lambda v: {"capacity": v}, bad_count | st.integers(2**31, 2**40)),
        st.builds(lambda v: {"state_dim": v}, bad_count),
        st.builds(lambda v: {"action_dim": v}, bad_count.filter(lambda v: v != 0)),
        st.builds(lambda v: {"seed": v}, st.integers(max_value=-1) | st.sampled_from([1.5, "0"])),
        st.builds(lambda v: {"retention": v}, junk.filter(lambda v: v is not None)),
        st.builds(lambda v: {"sampling": v}, junk.filter(lambda v: v is not None)),
        st.builds(
            lambda n: {"retention": KDE((0.0,) * n, (1.0,) * n)},
            st.integers(1, 8).filter(lambda n: n != 3),
        ),
    )
)
def test_memory_constructor_refuses_bad_arguments(kwargs):
    FUZZ_CASES["ReplayMemory(...)"] += 1
    arguments = {"capacity": 10, "state_dim": 2, "action_dim": 1, **kwargs}
    with pytest.raises((ValueError, TypeError, MemoryError)):
        ReplayMemory(**arguments)


@FUZZ
@given(
    low=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4),
    high=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4),
    C=st.one_of(st.floats(max_value=0.0), st.sampled_from([math.nan, math.inf, "10"])),
)
def test_kde_refuses_bad_bounds_and_constants(low, high, C):
    FUZZ_CASES["KDE(...)"] += 1
    valid_bounds = (
        len(low) == len(high) > 0
        and all(math.isfinite(v) for v in low + high)
        and all(a < b for a, b in zip(low, high, strict=False))
    )
    with pytest.raises((ValueError, TypeError)):
        KDE(low, high, C) if valid_bounds else KDE(low, high)


@FUZZ
@given(
    probabilities=st.one_of(
        bad_array((2,)),
        st.lists(st.floats(0, 1), min_size=2, max_size=2).filter(lambda p: abs(sum(p) - 1) > 1e-3),
        st.just([1.5, -0.5]),
    )
)
def test_mixture_refuses_bad_probabilities(probabilities):
    FUZZ_CASES["MixtureMemory(...)"] += 1
    a, b = ReplayMemory(4, 2, 1), ReplayMemory(4, 2, 1)
    with pytest.raises((ValueError, TypeError)):
        MixtureMemory([a, b], probabilities)


@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_damaged_memory_files_are_refused_or_identical(data):
    """A flipped, truncated or extended file never loads as a memory with other contents."""
    FUZZ_CASES["ReplayMemory.from_bytes"] += 1
    memory = filled_memory()
    payload = bytearray(memory.to_bytes())
    how = data.draw(st.sampled_from(["flip", "truncate", "append", "zero-run"]))
    if how == "flip":
        position = data.draw(st.integers(0, len(payload) - 1))
        payload[position] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "truncate":
        payload = payload[: data.draw(st.integers(0, len(payload) - 1))]
    elif how == "append":
        payload += data.draw(st.binary(min_size=1, max_size=64))
    else:
        start = data.draw(st.integers(0, len(payload) - 1))
        payload[start : start + 16] = bytes(len(payload[start : start + 16]))
    try:
        loaded = ReplayMemory.from_bytes(bytes(payload))
    except ValueError:
        return
    assert_same_memory(loaded, memory_snapshot(memory))  # the damage missed the contents


# ----------------------------------------------------------------------------- configs


CONFIG_FIELDS = {
    "memory": st.text().filter(lambda t: t not in memory_names()),
    "sampling": st.text().filter(lambda t: t not in sampling_names()),
    "capacity": bad_count,
    "trials": bad_count,
    "episodes": bad_count,
    "steps": bad_count,
    "eval_every": bad_count,
    "seed": st.integers(max_value=-1) | st.sampled_from([0.5, "1", None]),
    "n_coils": st.integers(5, 50) | bad_count,
    "beta": st.floats(1.0001, 1e9) | st.floats(-1e9, -1e-6) | st.sampled_from([math.nan, "a"]),
    "alpha": st.floats(1.0001, 1e9) | st.sampled_from([math.nan, math.inf, None]),
    "beta_final": st.floats(1.0001, 10) | st.sampled_from([math.nan, "x"]),
    "kde_c": st.floats(max_value=0.0) | st.sampled_from([math.nan, math.inf]),
    "per_alpha": st.floats(max_value=-1e-6) | st.sampled_from([math.nan]),
    "passive": st.sampled_from(["yes", 1, 0, None, "False"]),
    "ddpg": junk,
    "td3": junk,
    "sac": junk,
    "exploration": junk.filter(lambda v: v is not None),  # None: the agent's exploration
    "agent_options": junk.filter(lambda v: v is not None),  # None: the agent has none
}


@FUZZ
@given(field=st.sampled_from(sorted(CONFIG_FIELDS)), data=st.data())
def test_train_config_refuses_bad_fields(field, data):
    FUZZ_CASES["TrainConfig(...)"] += 1
    value = data.draw(CONFIG_FIELDS[field])
    with pytest.raises((ValueError, TypeError)):
        TrainConfig(**{field: value})


@FUZZ
@given(
    data=st.one_of(
        junk.filter(lambda v: v != {}),
        st.lists(finite),
        st.dictionaries(st.text(min_size=1), finite, min_size=1).filter(
            lambda d: not set(d) <= set(TrainConfig.__dataclass_fields__)
        ),
        st.builds(lambda d: {"ddpg": d}, st.dictionaries(st.text(min_size=1), finite, min_size=1)),
        st.builds(lambda v: {"exploration": {"decay": v}}, st.floats(1.01, 10) | st.just("x")),
    )
)
def test_train_config_from_dict_refuses_garbage(data):
    FUZZ_CASES["TrainConfig.from_dict"] += 1
    with pytest.raises(ValueError):
        TrainConfig.from_dict(data)


# ----------------------------------------------------------------------------- results files


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory, tiny_result):
    from retain.engine.results import write_result

    return write_result(tiny_result, tmp_path_factory.mktemp("result") / "r")


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_damaged_results_are_refused_with_value_error(result_dir, data, tmp_path_factory):
    """Damage to any file of a results directory: read_result raises ValueError, never
    another exception, and never returns altered metrics."""
    import shutil

    from retain.engine.results import read_result

    FUZZ_CASES["read_result"] += 1
    original = read_result(result_dir)
    copy = tmp_path_factory.mktemp("damaged") / "r"
    shutil.copytree(result_dir, copy)
    name = data.draw(st.sampled_from(["manifest.json", "config.json", "metrics.npz"]))
    path = copy / name
    raw = bytearray(path.read_bytes())
    how = data.draw(st.sampled_from(["flip", "truncate", "delete", "json"]))
    if how == "flip" and raw:
        position = data.draw(st.integers(0, len(raw) - 1))
        raw[position] ^= 1 << data.draw(st.integers(0, 7))
        path.write_bytes(bytes(raw))
    elif how == "truncate":
        path.write_bytes(bytes(raw[: data.draw(st.integers(0, max(len(raw) - 1, 0)))]))
    elif how == "delete":
        path.unlink()
    else:  # a well-formed JSON document of the wrong shape or with a wrong field
        manifest = json.loads((copy / "manifest.json").read_text())
        key = data.draw(st.sampled_from(sorted(manifest)))
        manifest[key] = data.draw(st.sampled_from([None, [], {}, "x", -1, 2.5]))
        document = data.draw(st.sampled_from([manifest, [manifest], "manifest", 7]))
        (copy / "manifest.json").write_text(json.dumps(document))
    try:
        loaded = read_result(copy)
    except ValueError:
        return
    # Only damage outside the data (e.g. a timestamp) may leave it readable, and then unchanged.
    np.testing.assert_array_equal(loaded.task, original.task)
    np.testing.assert_array_equal(loaded.train_reward, original.train_reward)
    assert loaded.config == original.config


def test_npz_members_are_checked_not_just_the_zip(tmp_path):
    """A metrics.npz rewritten as a valid zip with other arrays fails its checksum."""
    from retain.engine.driver import run
    from retain.engine.results import read_result, write_result

    config = TrainConfig(trials=1, episodes=1, eval_every=1, steps=5)
    path = write_result(run(config, progress=False), tmp_path / "r")
    buffer = io.BytesIO()
    np.savez(
        buffer,
        task=np.zeros((1, 2)),
        generalization=np.zeros((1, 2)),
        train_reward=np.zeros((1, 1)),
    )
    (path / "metrics.npz").write_bytes(buffer.getvalue())
    assert zipfile.is_zipfile(path / "metrics.npz")
    with pytest.raises(ValueError, match="checksum"):
        read_result(path)


# ----------------------------------------------------------------------------- CLI

text = st.text(alphabet=st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
bad_int_text = st.one_of(
    st.integers(max_value=0).map(str), st.sampled_from(["1.5", "x", "", "nan", "1e3", "0x10"])
)
bad_unit_text = st.one_of(
    st.floats(1.0001, 1e6).map(repr),
    st.floats(-1e6, -1e-6).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "abc", ""]),
)

TRAIN_OPTIONS = {
    "--trials": bad_int_text,
    "--episodes": bad_int_text,
    "--capacity": st.one_of(bad_int_text, st.just(str(2**31))),
    "--uniform-capacity": bad_int_text,
    "--steps": bad_int_text,
    "--eval-every": bad_int_text,
    "--substeps": bad_int_text,
    "--n-coils": st.one_of(bad_int_text, st.integers(5, 99).map(str)),
    "--seed": st.one_of(st.integers(max_value=-1).map(str), st.just("0.5")),
    "--beta": bad_unit_text,
    "--alpha": bad_unit_text,
    "--beta-final": bad_unit_text,
    "--kde-c": st.one_of(st.floats(-1e6, 0).map(repr), st.sampled_from(["nan", "inf", "x"])),
    "--memory": text.filter(lambda t: t not in memory_names()),
    "--sampling": text.filter(lambda t: t not in sampling_names()),
    "--ddpg.batch-size": bad_int_text,
    "--ddpg.gamma": st.sampled_from(["1.0", "-0.1", "nan", "2"]),
    "--ddpg.actor-lr": st.sampled_from(["0", "-1e-4", "nan", "inf"]),
    "--exploration.decay": st.sampled_from(["0", "1.5", "-1", "nan"]),
}
REPRODUCE_OPTIONS = {
    "figure": text.filter(lambda t: t not in ("fig3", "fig4", "fig5", "all")),
    "--scale": text.filter(lambda t: t not in ("smoke", "quick", "paper")),
    "--seed": st.integers(max_value=-1).map(str),
    "--backend": text.filter(lambda t: t not in ("local", "ray")),
    "--band": text.filter(lambda t: t not in ("t", "iqm")),
    "--address": st.just("ray://nowhere:1"),  # with the local backend
}


@pytest.fixture
def no_training(monkeypatch):
    """Fail loudly if bad arguments ever reach training."""
    from retain.engine import driver
    from retain.experiments import sweep

    def refuse(*args, **kwargs):
        raise AssertionError("bad arguments reached training")

    for module in (driver, sweep):
        monkeypatch.setattr(module, "run", refuse)


def exits_2(argv: list[str], capsys) -> str:
    from retain import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2, (argv, exit_info.value.code)
    error = capsys.readouterr().err
    assert error.strip(), f"no message for {argv}"
    return error


@settings(FUZZ, max_examples=80)  # ~3 bad values for each of 24 options; a parse takes ~0.2 s
@given(option=st.sampled_from(sorted(TRAIN_OPTIONS)), data=st.data())
def test_cli_train_refuses_bad_arguments(option, data, no_training, capsys, tmp_path):
    FUZZ_CASES["retain train"] += 1
    value = data.draw(TRAIN_OPTIONS[option])
    out = tmp_path / f"out-{FUZZ_CASES['retain train']}"
    exits_2(["train", option, value, "--out", str(out), "--no-progress"], capsys)
    assert not out.exists()


@settings(FUZZ, max_examples=50)  # one arithmetic rule: fewer cases (each parse takes ~0.2 s)
@given(episodes=st.integers(1, 500), every=st.integers(2, 50), data=st.data())
def test_cli_train_refuses_episodes_not_a_multiple_of_eval_every(
    episodes, every, data, no_training, capsys
):
    FUZZ_CASES["retain train"] += 1
    if episodes % every == 0:
        episodes += 1
    error = exits_2(["train", "--episodes", str(episodes), "--eval-every", str(every)], capsys)
    assert "multiple of eval_every" in error


@FUZZ
@given(option=st.sampled_from(sorted(REPRODUCE_OPTIONS)), data=st.data())
def test_cli_reproduce_refuses_bad_arguments(option, data, no_training, capsys, tmp_path):
    FUZZ_CASES["retain reproduce"] += 1
    value = data.draw(REPRODUCE_OPTIONS[option])
    out = tmp_path / f"out-{FUZZ_CASES['retain reproduce']}"
    figure = [value] if option == "figure" else ["fig3"]
    rest = [] if option == "figure" else [option, value]
    exits_2(["reproduce", *figure, "--scale", "smoke", *rest, "--out", str(out)], capsys)
    assert not out.exists()


@FUZZ
@given(
    what=st.sampled_from(["missing", "file", "empty", "foreign-sweep", "damaged-sweep"]),
    band=st.sampled_from(["t", "iqm"]),
)
def test_cli_report_refuses_what_is_not_a_reproduction(what, band, capsys, tmp_path):
    FUZZ_CASES["retain report"] += 1
    target = tmp_path / f"dir-{FUZZ_CASES['retain report']}"
    if what == "file":
        target.write_text("not a directory")
    elif what != "missing":
        target.mkdir()
        if what == "foreign-sweep":
            (target / "sweep.json").write_text(json.dumps({"format": "other"}))
        elif what == "damaged-sweep":
            (target / "sweep.json").write_text("{not json")
    exits_2(["report", str(target), "--band", band], capsys)


@FUZZ
@given(
    option=st.sampled_from(["--episodes", "--n-coils", "--substeps", "--controllers", "--seed"]),
    data=st.data(),
)
def test_cli_rollout_refuses_bad_arguments(option, data, capsys):
    FUZZ_CASES["retain rollout"] += 1
    values = {
        "--episodes": bad_int_text,
        "--n-coils": st.one_of(bad_int_text, st.integers(5, 99).map(str)),
        "--substeps": bad_int_text,
        "--controllers": text.filter(lambda t: t not in ("zero", "random", "hold")),
        "--seed": st.integers(max_value=-1).map(str),
    }
    exits_2(["rollout", option, data.draw(values[option])], capsys)
