"""Every example runs end to end (shortened) as a user would start it."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NUMBER = r"-?\d+\.\d+"


def run(script: str, *args: str) -> str:
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "TQDM_DISABLE": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_custom_jax_loop_with_functional_memories():
    out = run("jax_loop.py", "--episodes", "3", "--seeds", "2")
    assert re.search(rf"3 episodes x 2 seeds .* per seed: {NUMBER}, {NUMBER}", out), out


def test_sb3_td3_with_dual_buffer_on_magman():
    pytest.importorskip("stable_baselines3")
    out = run("sb3_td3_magman.py", "--steps", "400", "--kde-size", "100")
    assert re.search(rf"400 steps .* task {NUMBER}, generalization {NUMBER}", out), out
    assert re.search(rf"KDE memory {NUMBER}, last 100 experiences {NUMBER}", out), out


def test_pendulum_with_kde_buffer():
    pytest.importorskip("stable_baselines3")
    out = run("pendulum_kde.py", "--steps", "400", "--buffer-size", "200")
    assert re.search(rf"SAC \+ KDEReplayBuffer \(200 slots\), 400 steps .* return {NUMBER}", out)
