"""Write docs/api.md, the API reference, from the public names' signatures and docstrings.

    .venv/bin/python docs/make_api.py          # rewrite docs/api.md
    .venv/bin/python docs/make_api.py --check  # exit 1 if docs/api.md is out of date (tests)

Public names are those in the ``__all__`` of the modules below, each documented once, under the
module that defines it.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import re
import sys
from pathlib import Path

OUTPUT = Path(__file__).with_name("api.md")

# (module whose __all__ lists public names, what the section is for)
SECTIONS = [
    ("retain", "Top level: the names most code needs."),
    ("retain.envs", "The tasks: Gymnasium envs, vector envs, functional interface, wrappers."),
    ("retain.envs.magman", "Magman: pure, dtype-polymorphic JAX dynamics (jit/vmap/grad)."),
    ("retain.envs.open_loop", "Open-loop controllers on Magman: what ignoring the state scores."),
    ("retain.envs.pendulum", "The pendulum swing-up: pure JAX dynamics, Gymnasium env."),
    ("retain.envs.task", "ControlTask and EpisodicTask: what the engine needs of a task."),
    ("retain.envs.registry", "Tasks by name: the built-in ones and register_task."),
    ("retain.envs.env", "TaskEnv: one Gymnasium env over any task."),
    (
        "retain.envs.gymnax_tasks",
        "gymnax's continuous tasks as episodic tasks (extra: retain[gymnax]).",
    ),
    ("retain.envs.brax_tasks", "Brax's control tasks as episodic tasks (extra: retain[brax])."),
    ("retain.envs.vector", "TaskVectorEnv over any task, and the functional interface."),
    ("retain.memory", "Replay memories: retention, sampling, the imperative facade."),
    ("retain.memory.core", "The functional memory API (pure; jit/vmap-able)."),
    ("retain.memory.replay", "The imperative facade over the functional core: ReplayMemory."),
    ("retain.memory.mixture", "Several facades sampled as a mixture: MixtureMemory."),
    ("retain.memory.items", "Memories of items of any structure (pytrees): init/add/sample."),
    ("retain.memory.memory_file", "The memory file format: a versioned, checksummed npz."),
    ("retain.memory.policy", "What a retention or sampling policy provides; the registries."),
    ("retain.memory.rank", "Stochastic-rank retention: Expl(α), StochasticTDE(α) (JMLR 2018)."),
    ("retain.memory.precision", "KDE's float32 kernel rows against float64 eq. 7: slot agreement."),
    ("retain.box", "Box(low, high): the one map between a box and [-1, 1]."),
    ("retain.persist", "Crash-safe files: atomic writes, checked reads, checksums."),
    ("retain.compile_cache", "The persistent cache of compiled programs the CLI uses."),
    ("retain.numerics", "The numerics fingerprint: what decides a result's bits."),
    ("retain.agents.protocol", "Agent: what the engine needs of an agent, and nothing more."),
    ("retain.agents.registry", "Agents by name: the built-in ones and register_agent."),
    ("retain.agents.learner", "LearnerConfig: the settings every built-in agent owns."),
    ("retain.agents.ddpg", "DDPG as pure JAX functions over plain pytrees."),
    ("retain.agents.td3", "TD3: twin critics, target smoothing, a delayed actor."),
    ("retain.agents.sac", "SAC: a tanh-Gaussian actor, twin critics, a learned temperature."),
    ("retain.engine.exploration", "Exploration noise and its schedule ε_k (deterministic agents)."),
    ("retain.engine", "Training engine: train(config, key), vmapped trials, results."),
    ("retain.engine.training", "The pure training functions (one trial; vmapped by the driver)."),
    ("retain.engine.programs", "Which configurations share a compiled program (the keys)."),
    ("retain.engine.tuned", "Tuned settings per (task, agent), as data (tuned.toml)."),
    ("retain.integrations.sb3", "Stable-Baselines3 replay buffers (extra: retain[sb3])."),
    ("retain.integrations.flashbax", "flashbax buffers with retention (extra: retain[flashbax])."),
    ("retain.integrations.torchrl", "A TorchRL Writer with retention (extra: retain[torchrl])."),
]


def _signature(obj: object) -> str:
    try:
        text = str(inspect.signature(obj))
    except (TypeError, ValueError):
        return ""
    # Postponed annotations print as strings or ForwardRefs; show them as written in the code.
    text = re.sub(r"ForwardRef\('([^']*)'\)", r"\1", text)
    text = re.sub(r"<function (\w+) at 0x[0-9a-f]+>", r"\1", text)  # a default that is a function
    return re.sub(r"(: |-> )'([^']*)'", r"\1\2", text)


def _entry(name: str, obj: object) -> str:
    kind = "class" if inspect.isclass(obj) else "function" if callable(obj) else "value"
    if kind == "value":
        value = re.sub(r" at 0x[0-9a-f]+", "", repr(obj))  # addresses differ run to run
        header = f"### `{name}`\n\n```py\n{name} = {value}\n```\n"
    else:
        header = f"### `{name}` ({kind})\n\n```py\n{name}{_signature(obj)}\n```\n"
    doc = inspect.getdoc(obj) if kind != "value" else None
    return header + (f"\n{doc}\n" if doc else "")


def render() -> str:
    seen: set[int] = set()
    parts = [
        "# API reference\n",
        "Generated from the code by `docs/make_api.py` (a test checks it is current). "
        "Shapes use B for a batch, N for a memory's capacity, S / A for state / action length.\n",
    ]
    for module_name, about in SECTIONS:
        module = importlib.import_module(module_name)
        names = sorted(getattr(module, "__all__", ()), key=str.lower)
        entries = []
        for name in names:
            obj = getattr(module, name)
            if inspect.ismodule(obj) or id(obj) in seen:
                continue
            seen.add(id(obj))
            entries.append(_entry(name, obj))
        if entries:
            parts.append(f"## `{module_name}`\n\n{about}\n")
            parts.extend(entries)
    return "\n".join(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args()
    text = render()
    if args.check:
        if not OUTPUT.exists() or OUTPUT.read_text() != text:
            print(f"{OUTPUT} is out of date: run python docs/make_api.py", file=sys.stderr)
            return 1
        return 0
    OUTPUT.write_text(text)
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
