"""The persistent compile cache: where it lives, that `retain` uses it, that results do not
depend on it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from retain.compile_cache import ENV, compile_cache_dir, enable_compile_cache
from retain.engine.results import read_result


def test_the_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache_dir() == tmp_path / "xdg" / "retain" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compile_cache_dir() == Path.home() / ".cache" / "retain" / "jax"
    monkeypatch.setenv(ENV, str(tmp_path / "mine"))
    assert compile_cache_dir() == tmp_path / "mine"
    for off in ("off", "OFF", "0", "no", "false"):
        monkeypatch.setenv(ENV, off)
        assert compile_cache_dir() is None
        assert enable_compile_cache() is None


def test_a_directory_that_cannot_be_made_is_refused_by_name(monkeypatch, tmp_path):
    import jax

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv(ENV, str(blocker / "cache"))
    with pytest.raises(ValueError, match=f"{ENV}: cannot create .*a-file/cache"):
        enable_compile_cache()
    assert jax.config.jax_compilation_cache_dir == before  # nothing changed
    assert os.environ[ENV] == str(blocker / "cache")


def _train(out: Path, cache: str) -> None:
    args = ["train", "--trials", "2", "--episodes", "2", "--eval-every", "1", "--steps", "5"]
    args += ["--no-progress", "--out"]
    env = {**os.environ, ENV: cache}
    subprocess.run(
        [sys.executable, "-m", "retain", *args, str(out)], env=env, check=True, timeout=600
    )


@pytest.mark.slow
def test_the_command_fills_the_cache_and_results_do_not_depend_on_it(tmp_path):
    cache = tmp_path / "cache"
    _train(tmp_path / "cold", str(cache))
    entries = {p.name for p in cache.iterdir() if p.name.endswith("-cache")}
    assert entries, "retain train compiled nothing into RETAIN_COMPILE_CACHE"
    _train(tmp_path / "warm", str(cache))  # the programs load from the cache
    # (a program that compiled just under MIN_COMPILE_SECONDS the first time may be added now)
    assert entries <= {p.name for p in cache.iterdir() if p.name.endswith("-cache")}
    _train(tmp_path / "none", "off")
    cold, warm, none = (read_result(tmp_path / run) for run in ("cold", "warm", "none"))
    for name in ("task", "generalization", "train_reward"):
        np.testing.assert_array_equal(getattr(cold, name), getattr(warm, name))
        np.testing.assert_array_equal(getattr(cold, name), getattr(none, name))
