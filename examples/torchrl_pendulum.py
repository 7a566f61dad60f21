"""A TorchRL off-policy loop: DDPG in PyTorch on Gymnasium's Pendulum-v1, its replay buffer a
TorchRL ``TensorDictReplayBuffer`` whose writer is retain's ``RetentionWriter``.

``--buffer round-robin`` is TorchRL's default writer; ``kde`` the same buffer with
``writer=RetentionWriter(KDE(...))``, the one-argument swap; ``dual`` the paper's round-robin +
KDE pair mixed by β (``retain.integrations.torchrl.dual_buffer``). Each episode (200 steps)
is stored at once, then 200 updates of batches of 128.

    python examples/torchrl_pendulum.py [--buffer kde] [--episodes 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import copy
import time

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from tqdm import tqdm

from retain import KDE
from retain.integrations.torchrl import RetentionWriter, dual_buffer

CAPACITY, BATCH, STEPS = 5_000, 128, 200
GAMMA, TAU, NOISE, LR = 0.99, 0.005, 0.1, 1e-3
SCALE = torch.tensor([1.0, 1.0, 1.0 / 8.0])  # (cos θ, sin θ, θ̇ / 8): what the networks see
FEATURES = KDE(low=(-1.0,) * 4, high=(1.0,) * 4)  # the 3 observation numbers, then the action


def make_buffer(name: str, seed: int):
    generator = torch.Generator().manual_seed(seed)
    if name == "round-robin":
        return TensorDictReplayBuffer(storage=LazyTensorStorage(CAPACITY), generator=generator)
    if name == "kde":
        return TensorDictReplayBuffer(
            storage=LazyTensorStorage(CAPACITY),
            writer=RetentionWriter(FEATURES),
            generator=generator,
        )
    return dual_buffer(FEATURES, CAPACITY, beta=0.25, seed=seed)


def mlp(n_in: int, n_out: int, out: nn.Module | None = None) -> nn.Sequential:
    layers = [nn.Linear(n_in, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, n_out)]
    return nn.Sequential(*layers, *([out] if out else []))


def episode(env: gym.Env, actor: nn.Module, noise: float, seed: int | None) -> TensorDict:
    """One episode's transitions (200,) from the actor plus Gaussian noise."""
    raw, _ = env.reset(seed=seed)
    rows = []
    for _ in range(STEPS):
        s = torch.as_tensor(raw, dtype=torch.float32) * SCALE
        with torch.no_grad():
            a = (actor(s) + noise * torch.randn(1)).clamp(-1.0, 1.0)
        raw, reward, _terminated, _truncated, _ = env.step(2.0 * a.numpy())
        rows.append((s, a, float(reward), torch.as_tensor(raw, dtype=torch.float32) * SCALE))
    s, a, r, s2 = zip(*rows, strict=True)
    return TensorDict(
        {
            "observation": torch.stack(s),
            "action": torch.stack(a),
            "next": TensorDict(
                {"reward": torch.tensor(r)[:, None], "observation": torch.stack(s2)}, [STEPS]
            ),
        },
        [STEPS],
    )


def greedy_return(actor: nn.Module, seed: int) -> float:
    """Mean noise-free return over 5 episodes from fixed starts (untrained about -1,200;
    solved about -150)."""
    env = gym.make("Pendulum-v1")
    return float(
        np.mean([episode(env, actor, 0.0, seed + k)["next", "reward"].sum() for k in range(5)])
    )


def main(buffer_name: str = "kde", episodes: int = 40, seed: int = 0) -> tuple[float, float]:
    """Train one learner; returns its greedy return (untrained, final)."""
    torch.manual_seed(seed)  # the networks' init and the exploration noise
    env = gym.make("Pendulum-v1")
    actor, critic = mlp(3, 1, nn.Tanh()), mlp(4, 1)
    actor_target, critic_target = copy.deepcopy(actor), copy.deepcopy(critic)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=LR)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=LR)
    rb = make_buffer(buffer_name, seed)
    untrained = greedy_return(actor, 10_000)
    start = time.perf_counter()
    bar = tqdm(range(episodes), desc=f"{buffer_name} buffer", unit="ep")
    for k in bar:
        data = episode(env, actor, NOISE, seed + k if k == 0 else None)
        rb.extend(data)
        bar.set_postfix(train_return=f"{float(data['next', 'reward'].sum()):.0f}")
        for _ in range(STEPS):
            b = rb.sample(BATCH)
            s, a, r, s2 = (
                b["observation"],
                b["action"],
                0.1 * b["next", "reward"],
                b["next", "observation"],
            )
            with torch.no_grad():
                target = r + GAMMA * critic_target(torch.cat([s2, actor_target(s2)], -1))
            critic_loss = ((critic(torch.cat([s, a], -1)) - target) ** 2).mean()
            critic_opt.zero_grad()
            critic_loss.backward()
            critic_opt.step()
            actor_loss = -critic(torch.cat([s, actor(s)], -1)).mean()
            actor_opt.zero_grad()
            actor_loss.backward()
            actor_opt.step()
            with torch.no_grad():
                for net, tgt in ((actor, actor_target), (critic, critic_target)):
                    for p, q in zip(net.parameters(), tgt.parameters(), strict=True):
                        q.mul_(1 - TAU).add_(TAU * p)
    final = greedy_return(actor, 10_000)
    print(
        f"{buffer_name} buffer, {episodes} episodes in {time.perf_counter() - start:.1f} s; "
        f"greedy return {final:.0f} (untrained {untrained:.0f}; a solved swing-up scores about "
        "-150)"
    )
    return untrained, final


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument(
        "--buffer", choices=["round-robin", "kde", "dual"], default="kde",
        help="round-robin: TorchRL's default writer; kde, dual: retain's retention",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=40, help="training episodes")
    parser.add_argument("--seed", type=int, default=0, help="seeds torch, the env and the buffer")
    args = parser.parse_args()
    main(args.buffer, args.episodes, args.seed)
