"""A killed `retain train` resumes from its checkpoint, bit for bit; a checkpoint of another
run, or a damaged one, is refused by name."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from retain.agents.learner import paper_settings
from retain.agents.td3 import TD3Config
from retain.engine import TrainConfig, read_result
from retain.engine.driver import run

METRICS = ("task", "generalization", "train_reward", "saturation")
CONFIG = TrainConfig(
    agent="td3",
    td3=paper_settings(TD3Config, actor_hidden=(16, 16), critic_hidden=(16, 12)),
    memory="dual",
    capacity=60,
    uniform_capacity=60,
    trials=2,
    episodes=8,
    eval_every=2,
    steps=30,
)


class Stop(Exception):
    """Raised by a progress report to interrupt a run after some blocks."""


def interrupted(config: TrainConfig, out: Path, blocks: int) -> None:
    """Run ``config`` with a checkpoint after every block, stopping it after ``blocks``."""
    done = []

    def report(episodes: int) -> None:
        done.append(episodes)
        if len(done) > blocks:
            raise Stop

    with pytest.raises(Stop):
        run(config, progress=False, report=report, checkpoint=out, checkpoint_seconds=0.0)


def assert_same(a, b) -> None:
    for name in METRICS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.kernel.keys() == b.kernel.keys() and a.filled.keys() == b.filled.keys()
    for name in a.kernel:
        np.testing.assert_array_equal(a.kernel[name], b.kernel[name], err_msg=name)


def test_a_run_stopped_after_any_block_resumes_to_the_uninterrupted_bits(tmp_path):
    whole = run(CONFIG, progress=False)
    for blocks in (1, 3):
        where = tmp_path / f"after-{blocks}"
        interrupted(CONFIG, where, blocks)
        record = json.loads((where / "checkpoint.json").read_text())
        assert record["blocks"] == blocks
        resumed = run(CONFIG, progress=False, checkpoint=where, checkpoint_seconds=0.0)
        assert_same(whole, resumed)


def test_a_checkpoint_of_another_run_or_a_damaged_one_is_refused(tmp_path):
    where = tmp_path / "ck"
    interrupted(CONFIG, where, 1)
    other = dataclasses.replace(CONFIG, seed=1)
    with pytest.raises(ValueError, match="a checkpoint of another run"):
        run(other, progress=False, checkpoint=where)
    with pytest.raises(ValueError, match="a checkpoint of another run"):
        run(CONFIG, progress=False, trials=(0, 1), checkpoint=where)
    state = where / "state.npz"
    state.write_bytes(state.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(ValueError, match="corrupted: its checksum does not match; remove it"):
        run(CONFIG, progress=False, checkpoint=where)
    with pytest.raises(ValueError, match="vmapped"):
        run(CONFIG, progress=False, vmapped=False, checkpoint=where)


def test_retain_train_killed_then_run_again_resumes_and_cleans_up(tmp_path):
    """The command SIGKILLed once its first checkpoint is on disk, then run again: it says it
    resumes, writes the uninterrupted run's results and removes the checkpoint."""
    out = tmp_path / "run"
    args = [
        *("train", "--trials", "2", "--episodes", "30", "--eval-every", "2", "--steps", "40"),
        *("--memory", "dual", "--capacity", "80", "--uniform-capacity", "80", "--no-progress"),
        *("--checkpoint-seconds", "0", "--out", str(out)),
    ]
    command = [sys.executable, "-m", "retain", *args]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    checkpoint = Path(f"{out}.checkpoint")
    deadline = time.monotonic() + 300
    while not (checkpoint / "checkpoint.json").exists() and process.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    if not checkpoint.exists():
        pytest.skip("the run finished before it could be killed")
    again = subprocess.run(command, env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert f"resuming from {checkpoint}" in again.stdout + again.stderr
    assert not checkpoint.exists()
    config = read_result(out).config
    assert_same(read_result(out), run(config, progress=False))
