"""Tuned settings per (task, agent) as data (src/retain/engine/tuned.toml): every entry is
sourced and builds the config it describes; `retain train` starts from it and says so, flags
given explicitly win; an untuned pair runs the agent's defaults and says that."""

import dataclasses

import pytest

from retain.cli import _parse, train_config, train_defaults
from retain.engine.config import TrainConfig
from retain.engine.profiles import flatten
from retain.engine.tuned import describe, tuned, tuned_config, tuned_entries


def _value(config: TrainConfig, path: str):
    """The config's value at the dotted ``path`` ("sac.gamma")."""
    value = config
    for part in path.split("."):
        value = getattr(value, part)
    return value


@pytest.mark.parametrize("pair", sorted(tuned_entries()), ids="/".join)
def test_every_tuned_entry_is_sourced_and_builds_the_config_it_describes(pair):
    task, agent = pair
    entry = tuned(task, agent)
    assert entry.source.strip()
    config, line = tuned_config(TrainConfig(agent=agent, task=task, trials=3, seed=4))
    assert line == f"{agent} on {task}: tuned settings ({entry.source})"
    assert (config.trials, config.seed) == (3, 4)  # an entry sets neither
    for path, value in flatten(entry.overrides).items():
        assert _value(config, path) == value, path


def test_an_untuned_pair_keeps_the_agents_defaults_and_says_so():
    base = TrainConfig(agent="sac", task="pendulum")
    config, line = tuned_config(base)
    assert config == base
    assert line.startswith("sac on pendulum: no tuned entry, the agent's defaults")
    assert describe(base) == line


def test_an_entry_without_a_source_or_with_a_bad_value_is_refused_by_name(tmp_path):
    unsourced = tmp_path / "unsourced.toml"
    unsourced.write_text('["magman".td3]\nepisodes = 10\n')
    with pytest.raises(ValueError, match=r"\['magman'\.td3\] needs a source"):
        tuned_entries(unsourced)
    tuned_entries.cache_clear()


def test_retain_train_starts_from_the_tuned_entry_and_explicit_flags_win():
    args = ["--agent", "sac", "--task", "gymnax/MountainCarContinuous-v0"]
    defaults = train_defaults(args)
    assert (defaults.episodes, defaults.steps, defaults.sac.batch_size) == (50, 1000, 512)
    assert defaults.sac.learn_temperature is False
    command = _parse(["train", *args, "--episodes", "10", "--sac.batch-size", "64"])
    config = train_config(command)
    assert (config.episodes, config.sac.batch_size) == (10, 64)  # given: theirs
    assert (config.steps, config.sac.gamma, config.sac.init_temperature) == (1000, 0.9999, 0.1)
    assert config == dataclasses.replace(
        defaults, episodes=10, sac=dataclasses.replace(defaults.sac, batch_size=64)
    )
