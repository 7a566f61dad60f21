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
    # a score means something only beside its baselines
    assert "(zero current: -3.5; near-optimal reference: -0.207)" in out, out


def test_sb3_td3_with_dual_buffer_on_magman():
    pytest.importorskip("stable_baselines3")
    out = run("sb3_td3_magman.py", "--steps", "400", "--kde-size", "100")
    assert re.search(rf"400 steps .* task {NUMBER}, generalization {NUMBER}", out), out
    assert re.search(rf"KDE memory {NUMBER}, last 100 experiences {NUMBER}", out), out
    assert "(zero current -3.500 / -5.765; near-optimal reference -0.207 / -0.063)" in out, out


def test_pendulum_with_kde_buffer():
    pytest.importorskip("stable_baselines3")
    out = run("pendulum_kde.py", "--steps", "400", "--buffer-size", "200")
    assert re.search(
        rf"SAC \+ RetentionReplayBuffer \(200 slots\), 400 steps .* return {NUMBER}", out
    )
    assert re.search(rf"\(untrained {NUMBER}; a solved swing-up scores about -150;", out), out


#: The flashbax loop's learning check, measured for seeds 0-2 (AMD EPYC, AVX2) at 30 episodes x 2
#: learners: greedy returns -97 to -118 after training against -983 to -993 untrained (a
#: solved swing-up scores about -150). The required gain, 400, is under half of the smallest
#: seen (865).
FLASHBAX_GAIN = 400.0


def test_flashbax_ddpg_on_gymnax_pendulum_learns_with_the_retention_buffer():
    pytest.importorskip("flashbax")
    pytest.importorskip("gymnax")
    out = run("flashbax_gymnax.py", "--buffer", "kde", "--episodes", "30", "--seeds", "2")
    found = re.search(r"greedy return per seed: (-?\d+), (-?\d+) \(untrained (-?\d+);", out)
    assert found, out
    *final, untrained = (float(g) for g in found.groups())
    assert all(f > untrained + FLASHBAX_GAIN for f in final), out


#: The TorchRL loop's learning check, measured for seeds 0-2 (AMD EPYC, AVX2) at 20 episodes:
#: greedy returns -286, -103, -249 after training against -1058, -1134, -1108 untrained (a
#: solved swing-up scores about -150). The required gain, 350, is under half of the smallest
#: seen (772).
TORCHRL_GAIN = 350.0


def test_torchrl_ddpg_on_pendulum_learns_with_the_retention_writer():
    pytest.importorskip("torchrl")
    out = run("torchrl_pendulum.py", "--buffer", "kde", "--episodes", "20")
    found = re.search(r"greedy return (-?\d+) \(untrained (-?\d+);", out)
    assert found, out
    final, untrained = (float(g) for g in found.groups())
    assert final > untrained + TORCHRL_GAIN, out


#: The extras each example imports.
EXTRAS = {
    "sb3_td3_magman.py": ("stable_baselines3",),
    "pendulum_kde.py": ("stable_baselines3",),
    "flashbax_gymnax.py": ("flashbax", "gymnax"),
    "torchrl_pendulum.py": ("torchrl",),
}


@pytest.mark.parametrize(
    "script",
    [
        "jax_loop.py",
        "sb3_td3_magman.py",
        "pendulum_kde.py",
        "flashbax_gymnax.py",
        "torchrl_pendulum.py",
    ],
)
def test_every_examples_help_says_what_each_flag_does_and_its_default(script):
    for module in EXTRAS.get(script, ()):
        pytest.importorskip(module)
    out = run(script, "--help")
    entries = re.split(r"\n  (?=--)", out.split("options:", 1)[1])[1:]  # one per flag
    assert len(entries) >= 3, out
    for entry in entries:
        flag, _, said = entry.partition(" ")
        assert said.strip() and "(default:" in entry, f"{script} {flag}: {entry!r}"
