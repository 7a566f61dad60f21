"""``retain optimal``: the model-based reference scores."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tqdm.auto import tqdm

from retain.engine.config import MODEL_TASKS, TrainConfig
from retain.engine.profiles import ProfileName, profile_config
from retain.envs.planner import MPCConfig
from retain.persist import require_room, write_json


@dataclasses.dataclass(frozen=True)
class OptimalCommand:
    """The near-optimal reference: MPC on the true model from the task start and every
    generalization start; mean eq. 10 reward per step per start (the pendulum: its reward)."""

    task: str = "magman"
    """The task: magman, or pendulum (the swing-up; the Magman options below do not apply).
    Only these two have the model the planner needs."""
    profile: ProfileName = "paper-text"
    """The simulator's open choices (coil positions, rail ends) of this profile."""
    n_coils: int = 3
    """Coils of the magnetic manipulator (1..4)."""
    coil_origin: float | None = None
    """Position of coil 1 [m]; None: the profile's."""
    rail_bounce: float | None = None
    """Inward speed after a rail end [m/s]; None: the profile's."""
    seed: int = 0
    """Seed of the planner's samples."""
    mpc: MPCConfig = dataclasses.field(default_factory=MPCConfig)
    """Planner settings (for the pendulum the defaults span θ̇ ∈ [-40, 40] in the grid)."""
    out: Path | None = None
    """Also write the figures to this JSON file (atomically)."""


def optimal(command: OptimalCommand) -> None:
    """Run ``retain optimal``: print the reference's score per start."""
    from retain.envs.planner import PENDULUM_MPC, reference

    if command.out is not None:
        require_room(Path(command.out).parent, 64 * 1024, "the reference")
    if command.task not in MODEL_TASKS:
        raise ValueError(
            f"the reference plans on the task's model; task {command.task!r} has none (magman "
            "and pendulum do): its runs have no near-optimal score to compare against"
        )
    mpc = command.mpc
    if command.task == "pendulum":
        magman_options = [
            name
            for name in ("coil_origin", "rail_bounce", "n_coils")
            if getattr(command, name) != OptimalCommand.__dataclass_fields__[name].default
        ]
        if magman_options or command.profile != "paper-text":
            raise ValueError(
                f"{', '.join(magman_options) or 'profile'} belong to the Magman task, not "
                "--task pendulum"
            )
        params = TrainConfig(task="pendulum").params
        mpc = PENDULUM_MPC if mpc == MPCConfig() else mpc
    else:
        config = profile_config(TrainConfig(n_coils=command.n_coils), command.profile)
        changes = {
            name: getattr(command, name)
            for name in ("coil_origin", "rail_bounce")
            if getattr(command, name) is not None
        }
        params = dataclasses.replace(config, **changes).params
    with tqdm(total=1, desc="MPC from every start", unit="run") as bar:
        result = reference(params, mpc, command.seed)
        bar.update()
    names = [
        f"task start {params.task_start}",
        *(f"generalization {s}" for s in params.generalization_starts),
    ]
    print(f"\n{'start':<34}{'MPC reward/step':>18}")
    for name, value in zip(names, result.per_start, strict=True):
        print(f"{name:<34}{value:>18.3f}")
    print(f"{'generalization (mean)':<34}{result.generalization:>18.3f}")
    print(
        f"zero {'current' if command.task == 'magman' else 'voltage'}: task "
        f"{result.zero_task:.3f}, generalization {result.zero_generalization:.3f}; "
        f"{result.seconds:.1f} s"
    )
    if command.out is not None:
        write_json(Path(command.out), result._asdict())  # a few hundred bytes
        print(f"written to {command.out}")
