"""The mutation pass behind ``make mutation``: mutmut over the core modules, each module run
against the fast tests that cover it (docs/testing.md has the scores and the survivors).

    python tools/mutation.py                      # every group, resuming where it stopped
    python tools/mutation.py retention --workers 1
    python tools/mutation.py --summary            # the table of what has run, nothing more
    python tools/mutation.py retention --survivors  # each surviving mutant's diff
    python tools/mutation.py sac --sample 60      # 60 of the mutants not yet run, at random

Each group works in ``.cache/mutation/<group>/`` (mutmut's own ``mutants/`` tree and results),
so a pass that is stopped resumes: a mutant with a result is not run again. mutmut notices a
changed function or test file and runs what it affects again. Mutants in validation
(``__post_init__``) and serialization (``*_dict``) and string mutations (error messages) are
left out: the bad-input tests guard those, and they are not among the fast tests.

mutmut forgets results where they may have changed: every result of a function that an edited
test file covered, and every result of the group when its test selection (``Group.tests``)
or the pytest arguments change. A survivor killed by a new test is therefore checked by planting it
by hand (docs/testing.md), and the next pass runs the module anew.

``--sample K`` runs K of a group's mutants that have no result, drawn uniformly (seeded by
``--seed``): where a whole module would take hours, its score over a sample is an unbiased
estimate of the whole module's, and the summary's interval says how close.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path
from statistics import NormalDist

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".cache" / "mutation"
MUTMUT = Path(sys.executable).with_name("mutmut")
#: Functions whose mutants are not run (see the module docstring).
LEFT_OUT = ("__post_init__", "retention_to_dict", "retention_from_dict", "to_dict", "from_dict")
#: mutmut's result codes, as its own ``mutmut results`` names them.
STATUS = {0: "survived", 1: "killed", 3: "killed", 33: "no tests", 5: "no tests", 36: "timeout"}
STATUS.update({24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout", -11: "crashed"})
#: The suffix of the copy of mutmut's result file kept aside, and how often it is taken.
KEPT, KEEP_EVERY_S = ".kept", 20.0


@dataclasses.dataclass(frozen=True)
class Group:
    """One module and the fast tests that cover it; ``functions``: only these (all if empty)."""

    name: str
    source: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()

    @property
    def module(self) -> str:
        return ".".join(Path(self.source).with_suffix("").parts[1:])


MEMORY_TESTS = (
    "tests/test_memory_core.py",
    "tests/test_replay_memory.py",
    "tests/test_selection_sampling.py",
    # the two long drift checks (31 s and 16 s) repeat what the small exact ones check
    "--deselect=tests/test_memory_core.py::test_kde_slots_equal_naive_eq7_on_20000_inserts_at_n_1000",
    "--deselect=tests/test_memory_core.py::test_kde_densities_stay_exact_after_250000_inserts",
)
#: core.py's checks of a user's policy (a bad slot, a state that changes shape, a branch on a
#: traced value) are tested with policies from outside the package (the result-reading test
#: starts subprocesses: left out)
USER_POLICY_TESTS = (
    "tests/test_user_policies.py",
    "--deselect=tests/test_user_policies.py::"
    "test_a_result_holding_ones_own_policy_is_read_after_an_import_never_called_damaged",
)
#: The learner's fast tests: the reference update and action path, and the learning check.
#: test_engine.py is left out: its whole-run comparisons took minutes per surviving mutant
#: (2 mutants in 4 minutes, measured), and the reference tests check the same update.
LEARNER_TESTS = ("tests/test_ddpg_reference.py", "tests/test_learning.py")
#: TD3's and SAC's: their reference updates and action paths (test_agents.py, without the two
#: whole-run comparisons: a minute per mutant) and the learning check.
AGENT_TESTS = (
    "tests/test_agents.py",
    "tests/test_learning.py",
    "--deselect=tests/test_agents.py::"
    "test_the_staged_driver_runs_the_single_programs_algorithm_for_every_agent",
    "--deselect=tests/test_agents.py::test_agents_learn_differently_and_reproduce_from_the_seed",
)
#: training.py's paths that the learner's tests do not take, each one engine run or two: a
#: sample of 150 mutants run without them left 29 survivors, 19 of them killed by these
#: (docs/testing.md)
ENGINE_PATH_TESTS = (
    "tests/test_engine.py::test_prioritized_sampling_and_beta_schedule_train",  # a rising β
    "tests/test_engine.py::test_stages_are_shared_by_configs_that_differ_elsewhere",  # inputs
    "tests/test_engine.py::test_the_update_stage_returns_the_memories_only_where_it_writes_them",
    "tests/test_user_policies.py::"
    "test_the_engine_gives_a_users_sampler_the_progress_of_each_episode_by_its_name",
    "tests/test_selection_sampling.py::"
    "test_the_engine_runs_every_new_sampler_reproducibly_and_counts_replays",  # planned episodes
    "tests/test_selection_sampling.py::test_the_engine_counts_each_draw_in_the_memory_it_came_from",
    "tests/test_open_choices.py::test_without_replacement_trains_and_needs_uniform_sampling",
    "tests/test_open_choices.py::test_saturation_is_recorded_per_evaluation",
    "tests/test_tasks.py",  # episodic tasks: resets, terminations, held-out evaluation
    "tests/test_gymnax.py",  # an observation of 3 dimensions
)
#: training.py's rollout and update, not its set-up, stage plumbing or the pure API's wrappers
ROLLOUT_AND_UPDATE = ("policy", "saturation", "evaluate", "rollout", "_rollout", "normalized")
ROLLOUT_AND_UPDATE += ("act", "learn", "_learn", "update")
ROLLOUT_AND_UPDATE += ("_exploring", "_episodic_rollout", "_evaluate_resets")
GROUPS = (
    Group("retention", "src/retain/memory/retention.py", MEMORY_TESTS),
    Group(
        "sampling",
        "src/retain/memory/sampling.py",
        # plan_without_replacement's own test (no memory test reaches it)
        (
            *MEMORY_TESTS,
            "tests/test_open_choices.py::"
            "test_batches_without_replacement_draw_each_experience_evenly",
        ),
    ),
    Group("core", "src/retain/memory/core.py", (*MEMORY_TESTS, *USER_POLICY_TESTS)),
    # test_agents too: its seam tests (the bounds an init is given, float32 under x64, the
    # protocol's metrics) killed every real survivor of a pass over the learner's tests alone
    Group("ddpg", "src/retain/agents/ddpg.py", ("tests/test_ddpg_reference.py", *AGENT_TESTS)),
    Group("td3", "src/retain/agents/td3.py", AGENT_TESTS),
    Group("sac", "src/retain/agents/sac.py", AGENT_TESTS),
    Group(
        "training",
        "src/retain/engine/training.py",
        (*LEARNER_TESTS, *ENGINE_PATH_TESTS),
        ROLLOUT_AND_UPDATE,
    ),
)


def _functions(source: Path) -> list[tuple[str | None, str]]:
    """(class or None, name) of every function and method at the top of ``source``."""
    found = []
    for node in ast.parse(source.read_text()).body:
        if isinstance(node, ast.FunctionDef):
            found.append((None, node.name))
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    found.append((node.name, item.name))
    return found


def _mangled(cls: str | None, name: str) -> str:
    """mutmut's name for a function's mutants, before ``__mutmut_<n>``."""
    return f"x_{name}" if cls is None else f"xǁ{cls}ǁ{name}"


def _prepare(group: Group) -> Path:
    """The group's work directory: the checkout's src and tests, and a pyproject.toml that is
    the project's own plus mutmut's settings for this group."""
    work = WORK / group.name
    work.mkdir(parents=True, exist_ok=True)
    for name in ("src", "tests"):
        link = work / name
        if not link.is_symlink():
            link.symlink_to(ROOT / name, target_is_directory=True)
    settings = {
        "source_paths": ["src"],
        "only_mutate": [group.source],
        "pytest_add_cli_args_test_selection": list(group.tests),
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-W", "ignore"],
        "disable_mutation_types": ["string"],
        # mutmut's limit is (the tests' measured time + this) x 30 CPU seconds, and the CPU time
        # includes XLA's compiling threads: a mutant whose tests ran in 0.1 s with a warm
        # compile cache got 33 s to recompile them, and 8 of TD3's first 14 "timed out"
        "timeout_constant": 20.0,
        # JAX is imported (not used) before forking: forking a process that has started XLA's
        # threads can deadlock
        "process_isolation": "forkserver",
        "forkserver_warmup": "import",
        "preload_modules": ["jax", "numpy", "optax"],
    }
    lines = ["", "[tool.mutmut]"] + [f"{k} = {json.dumps(v)}" for k, v in settings.items()]
    text = (ROOT / "pyproject.toml").read_text() + "\n".join(lines) + "\n"
    if not (work / "pyproject.toml").exists() or (work / "pyproject.toml").read_text() != text:
        (work / "pyproject.toml").write_text(text)
    return work


def _sync_unmutated(group: Group, work: Path) -> None:
    """Bring the group's copy of every *other* source file up to date. mutmut copies src once
    and regenerates only the mutated file, but copies the tests at every run: without this,
    a pass resumed after a change elsewhere in src would run new tests on old code."""
    copy = work / "mutants" / "src"
    if not copy.exists():
        return  # mutmut's first run copies everything
    for source in (ROOT / "src").rglob("*.py"):
        relative = source.relative_to(ROOT)
        target = work / "mutants" / relative
        if str(relative) == group.source:
            continue
        if not target.exists() or target.read_bytes() != source.read_bytes():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def _mutant_names(group: Group, work: Path) -> list[str]:
    """Every mutant of ``group`` that the pass runs, as mutmut names them."""
    from mutmut.mutation.file_mutation import mutate_file_contents

    cwd = Path.cwd()
    os.chdir(work)  # mutmut reads its settings from the working directory
    try:
        names = mutate_file_contents(group.source, (ROOT / group.source).read_text()).mutant_names
    finally:
        os.chdir(cwd)
    wanted = {
        _mangled(cls, name)
        for cls, name in _functions(ROOT / group.source)
        if name not in LEFT_OUT and (not group.functions or name in group.functions)
    }
    return [f"{group.module}.{n}" for n in names if n.rsplit("__mutmut_", 1)[0] in wanted]


def _meta(group: Group, work: Path) -> Path:
    """mutmut's result file for ``group`` (it rewrites it in place as mutants finish)."""
    return work / "mutants" / f"{group.source}.meta"


def _read_meta(path: Path) -> dict[str, int | None] | None:
    """The results in a mutmut result file, or None if it is missing, empty or cut short."""
    try:
        return json.loads(path.read_text())["exit_code_by_key"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _kept(meta: Path) -> Path:
    """Where the good copy of mutmut's result file ``meta`` is kept."""
    return meta.with_name(meta.name + KEPT)


def _recover_meta(group: Group, work: Path) -> None:
    """If a stopped pass left mutmut's result file empty or cut short (mutmut writes it in
    place, and would stop on it), put its last good copy back, or remove it if there is none."""
    meta = _meta(group, work)
    if not meta.exists() or _read_meta(meta) is not None:
        return
    kept = _read_meta(_kept(meta))
    print(
        f"{group.name}: {meta} is unreadable (a pass stopped while mutmut wrote it); "
        + (f"back to its last good copy ({len(kept)} results)" if kept else "no good copy"),
        file=sys.stderr,
    )
    if kept is not None:
        shutil.copyfile(_kept(meta), meta)
    else:
        meta.unlink()


def _results(group: Group, work: Path) -> dict[str, int | None]:
    """Each mutant's exit code, from mutmut's result file (recovered first, see
    :func:`_recover_meta`)."""
    _recover_meta(group, work)
    return _read_meta(_meta(group, work)) or {}


def _keep_meta(group: Group, work: Path) -> None:
    """Copy mutmut's result file aside (atomically) if it reads back whole."""
    meta = _meta(group, work)
    if meta.exists() and _read_meta(meta) is not None:
        kept = _kept(meta)
        staging = kept.with_name(kept.name + ".tmp")
        shutil.copyfile(meta, staging)
        os.replace(staging, kept)


def sample_of(pending: list[str], sample: int | None, seed: int, group: str) -> list[str]:
    """``sample`` of the mutants ``pending``, drawn uniformly without replacement (a generator
    seeded by the group's name and ``seed``), in their order; all of them if ``sample`` is
    None or not smaller."""
    if sample is None or sample >= len(pending):
        return list(pending)
    chosen = set(random.Random(f"{group}:{seed}").sample(pending, sample))
    return [name for name in pending if name in chosen]


def run_group(group: Group, workers: int, sample: int | None = None, seed: int = 0) -> None:
    """Run every mutant of ``group`` that has no result yet (mutmut prints its progress), or
    ``sample`` of them drawn uniformly with ``seed`` (in file order)."""
    work = _prepare(group)
    names = _mutant_names(group, work)
    done = _results(group, work)
    pending = [n for n in names if done.get(n) is None]
    pending = sample_of(pending, sample, seed, group.name)
    print(f"{group.name}: {len(names)} mutants, {len(pending)} to run", flush=True)
    if not pending:
        return
    _sync_unmutated(group, work)
    env = dict(os.environ, RETAIN_COMPILE_CACHE=str(WORK / "jax"))
    # mutmut rewrites its result file in place as mutants finish, so a pass stopped during a
    # write leaves it empty: a good copy is kept aside as the pass goes (see _recover_meta)
    process = subprocess.Popen(
        [str(MUTMUT), "run", "--max-children", str(workers), *pending], cwd=work, env=env
    )
    try:
        while process.poll() is None:
            _keep_meta(group, work)
            time.sleep(KEEP_EVERY_S)
    finally:
        process.wait()
        _keep_meta(group, work)


def wilson_interval(
    killed: int, judged: int, z: float = NormalDist().inv_cdf(0.95)
) -> tuple[float, float]:
    """The 90% Wilson interval of a score ``killed / judged``: where the mutants run are a
    uniform sample of the module's, the whole module's score lies in it (90% of samples)."""
    if judged == 0:
        return (float("nan"), float("nan"))
    p, n = killed / judged, judged
    shrink = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / shrink
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / shrink
    return (max(0.0, centre - half), min(1.0, centre + half))


def summary(groups: tuple[Group, ...]) -> list[dict]:
    """Per group: mutants in scope, each status's count, and the score killed / (killed +
    survived + timeout) over the mutants that have run, with its 90% interval (meaningful
    for the whole module where those are a uniform sample: ``--sample``)."""
    rows = []
    for group in groups:
        work = _prepare(group)
        names = _mutant_names(group, work)
        results = _results(group, work)
        counts: dict[str, int] = {}
        for name in names:
            code = results.get(name)
            status = "not run" if code is None else STATUS.get(code, f"exit {code}")
            counts[status] = counts.get(status, 0) + 1
        judged = sum(counts.get(k, 0) for k in ("killed", "survived", "timeout"))
        score = counts.get("killed", 0) / judged if judged else float("nan")
        low, high = wilson_interval(counts.get("killed", 0), judged)
        rows.append(
            {"group": group.name, "mutants": len(names), **counts, "score": score}
            | {"score 90% low": low, "score 90% high": high}
        )
    return rows


def survivors(group: Group) -> None:
    work = _prepare(group)
    results = _results(group, work)
    for name in _mutant_names(group, work):
        if results.get(name) == 0:
            subprocess.run([str(MUTMUT), "show", name], cwd=work, check=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("groups", nargs="*", help=f"of {[g.name for g in GROUPS]} (all if none)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--summary", action="store_true", help="print the table only")
    parser.add_argument("--survivors", action="store_true", help="print surviving mutants")
    parser.add_argument(
        "--sample", type=int, metavar="K", help="run K of each group's pending mutants, at random"
    )
    parser.add_argument("--seed", type=int, default=0, help="the sample's seed")
    args = parser.parse_args()
    if args.sample is not None and args.sample < 1:
        parser.error(f"--sample must be a positive count of mutants, got {args.sample}")
    by_name = {g.name: g for g in GROUPS}
    unknown = sorted(set(args.groups) - set(by_name))
    if unknown:
        parser.error(f"unknown group(s) {unknown}; choose from {sorted(by_name)}")
    if not MUTMUT.exists() or shutil.which(str(MUTMUT)) is None:
        sys.exit("mutmut is not installed: `make mutation` installs it (the mutation extra)")
    groups = tuple(by_name[n] for n in args.groups) or GROUPS
    if args.survivors:
        for group in groups:
            survivors(group)
        return
    if not args.summary:
        start = time.monotonic()
        for group in groups:
            run_group(group, args.workers, args.sample, args.seed)
        print(f"mutation pass: {time.monotonic() - start:.0f} s")
    rows = summary(groups)
    columns = ["group", "mutants", "killed", "survived", "timeout", "no tests", "not run", "score"]
    columns += ["score 90% low", "score 90% high"]
    print(" | ".join(columns))
    for row in rows:
        cells = [row.get(c, 0) for c in columns]
        print(" | ".join(f"{c:.3f}" if isinstance(c, float) else str(c) for c in cells))
    (WORK / "summary.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
