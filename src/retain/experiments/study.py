"""Sensitivity studies: which of the choices the paper leaves open decide its claims.

A *study* is a set of *variants* (each a set of config overrides, e.g. the authors' coil
positions) crossed with a set of *methods* (each a set of overrides too, e.g. FIFO + KDE with
β = 0.25), trained at a *scale*. Every (variant, method) is a run of the same resumable job
machinery as ``retain reproduce``; the report decides the paper's claims for every variant with
the same tests (docs/study.md).

Overrides are flat dicts of config paths: ``{"coil_origin": 0.0, "exploration.process":
"random_walk"}``. They apply in the order scale -> profile -> variant -> method; an unknown path
or a bad value is refused, naming it, before any work.

The built-in study ``open-choices`` varies one factor at a time from the paper-text defaults
(every factor of docs/protocol.md "open choices"), plus all the authors'-code factors together.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from retain._checks import reads
from retain.engine.config import READ_WHEN, TrainConfig
from retain.engine.profiles import FACTORS, PROFILES, apply_overrides, flatten, profile_config
from retain.experiments.figures import SCALE_SPECS, Run, ScaleSpec
from retain.experiments.sweep import Backend, Job, execute_jobs, reference_tasks
from retain.persist import read_checked, write_json

STUDY_FORMAT = "retain.study"
STUDY_VERSION = 1
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")

#: Study scales: smoke (tests), screen (10 trials x 2000 episodes), confirm (30 x 2000).
STUDY_SCALES: dict[str, ScaleSpec] = {
    "smoke": SCALE_SPECS["smoke"],
    "screen": ScaleSpec(trials=10, episodes=2000, eval_every=20, trial_batch=10),
    "confirm": SCALE_SPECS["paper"],
}


#: Methods by name (the names ``retain reproduce`` gives its runs, so the claims apply).
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "fifo": ("FIFO", {}),
    "hypothetical-a0.5": ("FIFO, α = 0.5", {"memory": "hypothetical", "alpha": 0.5}),
    "hypothetical-a1": ("FIFO, α = 1", {"memory": "hypothetical", "alpha": 1.0}),
    "fig4-passive": ("FIFO + passive memories", {"passive": True}),
    "tde": ("TDE", {"memory": "tde"}),
    "dual-b0.25": ("FIFO + KDE, β = 0.25", {"memory": "dual", "beta": 0.25}),
    "dual-b0.5": ("FIFO + KDE, β = 0.5", {"memory": "dual", "beta": 0.5}),
    "dual-b0.75": ("FIFO + KDE, β = 0.75", {"memory": "dual", "beta": 0.75}),
    "fifo-4000": ("FIFO, 4000", {"capacity": 4000}),
    "dual-b0.25-0.75": (
        "FIFO + KDE, β 0.25 → 0.75",
        {"memory": "dual", "beta": 0.25, "beta_final": 0.75},
    ),
}
#: The default methods of a study, and every configuration of Figures 3-5 (+ the β ramp).
DEFAULT_METHODS: tuple[str, ...] = ("fifo", "hypothetical-a0.5", "dual-b0.25")
PAPER_METHODS: tuple[str, ...] = (
    "fifo",
    "hypothetical-a0.5",
    "hypothetical-a1",
    "fig4-passive",
    "tde",
    "dual-b0.25",
    "dual-b0.5",
    "dual-b0.75",
    "fifo-4000",
)


@dataclasses.dataclass(frozen=True)
class Arm:
    """A named set of overrides: a variant or a method."""

    name: str
    label: str
    overrides: tuple[tuple[str, Any], ...]

    def as_dict(self) -> dict[str, Any]:
        return dict(self.overrides)


@dataclasses.dataclass(frozen=True)
class Study:
    """Variants x methods under one profile."""

    name: str
    variants: tuple[Arm, ...]
    methods: tuple[Arm, ...]
    profile: str = "paper-text"
    trials: tuple[tuple[str, int], ...] = ()
    """Cells ("variant/method") trained with more trials than the scale's, and how many: the
    added trials have new seeds, the scale's are kept (:func:`extend`)."""

    @property
    def cells(self) -> set[str]:
        """Every cell's name, "variant/method"."""
        return {f"{v.name}/{m.name}" for v in self.variants for m in self.methods}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description (what ``study.json`` records)."""
        arm = lambda a: {"name": a.name, "label": a.label, "overrides": a.as_dict()}  # noqa: E731
        held = {
            "name": self.name,
            "profile": self.profile,
            "variants": [arm(v) for v in self.variants],
            "methods": [arm(m) for m in self.methods],
        }
        return {**held, "trials": dict(self.trials)} if self.trials else held


# --------------------------------------------------------------------------- studies


def _arm(name: Any, overrides: Any, label: str | None, kind: str) -> Arm:
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(
            f"{kind} name {name!r} must be letters, digits and . _ + - (a file-safe name)"
        )
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{kind} {name!r} must be a table of config overrides, got {overrides!r}")
    flat = flatten(overrides)
    return Arm(name, label or name, tuple(sorted(flat.items())))


def open_choices(methods: tuple[str, ...] = DEFAULT_METHODS) -> Study:
    """The built-in study: the defaults, each factor alone, all authors'-code factors together."""
    variants = [Arm("default", "paper text (defaults)", ())]
    variants += [_arm(f.name, f.overrides, f.description, "variant") for f in FACTORS]
    variants.append(
        _arm("authors-code", PROFILES["authors-code"], "all authors'-code factors", "variant")
    )
    return Study("open-choices", tuple(variants), builtin_methods(methods))


def builtin_methods(names: tuple[str, ...] | list[str]) -> tuple[Arm, ...]:
    """Built-in methods by name (see :data:`METHODS`)."""
    arms = []
    for name in names:
        if name not in METHODS:
            raise ValueError(f"unknown method {name!r}; built-in methods: {sorted(METHODS)}")
        label, overrides = METHODS[name]
        arms.append(Arm(name, label, tuple(sorted(overrides.items()))))
    return tuple(arms)


#: The kernel widths of the built-in study ``kernel-width`` (C of eq. 7; "auto": the
#: neighbours'-mass rule, retain.memory.retention.neighbours_mass_constant).
KERNEL_WIDTHS: tuple[float | str, ...] = (1.0, 3.0, 10.0, 30.0, "auto")
#: Its methods: the runs whose results read C (KDE's passive coverage, FIFO + KDE), and FIFO,
#: which does not, for the β claim.
KERNEL_WIDTH_METHODS: tuple[str, ...] = ("fifo", "fig4-passive", "dual-b0.25")


def kernel_width(methods: tuple[str, ...] = KERNEL_WIDTH_METHODS) -> Study:
    """The built-in study of KDE's kernel constant: one variant per C of :data:`KERNEL_WIDTHS`
    (``c10`` is the paper-text default, so its cells equal the default variant's)."""
    variants = tuple(
        Arm(
            "auto" if C == "auto" else f"c{C:g}",
            "C = auto (neighbours' mass rule)" if C == "auto" else f"C = {C:g}",
            (("kde_c", C),),
        )
        for C in KERNEL_WIDTHS
    )
    return Study("kernel-width", variants, builtin_methods(methods))


BUILTIN_STUDIES = {"open-choices": open_choices, "kernel-width": kernel_width}


def load_study(source: str | os.PathLike) -> Study:
    """A built-in study by name, or a study file (.toml or .json).

    A study file::

        name = "my-study"
        profile = "paper-text"                  # optional
        methods = ["fifo", "dual-b0.25"]        # optional: built-in methods, or a table
        [variants.default]                      # no overrides
        [variants.coils]
        coil_origin = 0.0
        [variants.noise.exploration]
        process = "random_walk"

    ``methods`` may also be a table like ``variants`` (name -> overrides). ValueError on
    anything it does not know, naming it.
    """
    if str(source) in BUILTIN_STUDIES:
        return BUILTIN_STUDIES[str(source)]()
    path = Path(source)
    if not path.is_file():
        raise ValueError(
            f"{source!r} is neither a built-in study {tuple(BUILTIN_STUDIES)} nor a readable file"
        )
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ValueError(f"{path} is not a valid study file: {error}") from error
    if path.suffix not in (".toml", ".json"):
        raise ValueError(f"{path}: a study file ends in .toml or .json")
    return study_from_dict(data, str(path))


def study_from_dict(data: Any, where: str = "study") -> Study:
    """A :class:`Study` from its dict form (a parsed study file)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: a study must be a table, got {type(data).__name__}")
    unknown = set(data) - {"name", "profile", "variants", "methods", "trials"}
    if unknown:
        raise ValueError(f"{where}: unknown study key(s) {sorted(unknown)}")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(f"{where}: study name {name!r} must be a file-safe name")
    profile = data.get("profile", "paper-text")
    if profile not in PROFILES:
        raise ValueError(f"{where}: unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    variants = data.get("variants")
    if not isinstance(variants, dict) or not variants:
        raise ValueError(f"{where}: needs a non-empty [variants] table (name -> overrides)")
    methods = data.get("methods", list(DEFAULT_METHODS))
    if isinstance(methods, list):
        method_arms = builtin_methods(methods)
    elif isinstance(methods, dict) and methods:
        method_arms = tuple(_arm(n, o, None, "method") for n, o in methods.items())
    else:
        raise ValueError(f"{where}: methods must be a list of built-in names or a table")
    if not method_arms:
        raise ValueError(f"{where}: needs at least one method")
    variant_arms = tuple(_arm(n, o, None, "variant") for n, o in variants.items())
    trials = data.get("trials", {})
    if not isinstance(trials, dict):
        raise ValueError(f"{where}: trials must be a table of cell ('variant/method') -> trials")
    study = Study(name, variant_arms, method_arms, profile)
    return extend(study, trials) if trials else study


def extend(study: Study, trials: Mapping[str, int]) -> Study:
    """``study`` with the cells of ``trials`` ("variant/method" -> trials) trained with that
    many trials instead of the scale's. Trials beyond the scale's get new seeds (trial i's key
    is the i-th of the seed's split, whatever the count); the stored ones are kept, so a
    finished study grows by the added jobs only. ValueError on an unknown cell or a count
    that is not a positive integer."""
    for cell, count in trials.items():
        if cell not in study.cells:
            raise ValueError(
                f"unknown cell {cell!r}; study {study.name!r} has {sorted(study.cells)}"
            )
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ValueError(f"cell {cell!r}: trials must be a positive integer, got {count!r}")
    return dataclasses.replace(
        study, trials=tuple(sorted({**dict(study.trials), **trials}.items()))
    )


def select(
    study: Study,
    methods: tuple[str, ...] | None = None,
    variants: tuple[str, ...] | None = None,
    profile: str | None = None,
) -> Study:
    """``study`` with built-in ``methods`` ("paper" = :data:`PAPER_METHODS`), only the named
    ``variants`` and another ``profile``; None keeps the study's own."""
    if methods is not None:
        names = [n for m in methods for n in (PAPER_METHODS if m == "paper" else (m,))]
        study = dataclasses.replace(study, methods=builtin_methods(tuple(dict.fromkeys(names))))
    if variants is not None:
        known = {v.name: v for v in study.variants}
        missing = [v for v in variants if v not in known]
        if missing:
            raise ValueError(
                f"unknown variant(s) {missing}; study {study.name!r} has {sorted(known)}"
            )
        study = dataclasses.replace(study, variants=tuple(known[v] for v in variants))
    if profile is not None:
        if profile not in PROFILES:
            raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
        study = dataclasses.replace(study, profile=profile)
    return study


def _cell_config(base: TrainConfig, variant: Arm, method: Arm) -> TrainConfig:
    """``base`` under ``variant`` then ``method``. A variant's setting that the cell never reads
    (READ_WHEN: ``kde_c`` on FIFO) is left out of it, so the cell is the plain method; a
    setting that none of the study's cells would read is still refused, by the config."""
    where = f"method {method.name!r} of variant {variant.name!r}"
    gated = {k: v for k, v in variant.overrides if k in READ_WHEN and k not in method.as_dict()}
    plain = {k: v for k, v in variant.overrides if k not in gated}
    probe = apply_overrides(base, {**plain, **method.as_dict()}, where)
    seen = {**{f.name: getattr(probe, f.name) for f in dataclasses.fields(probe)}, **gated}
    read = {k: v for k, v in gated.items() if reads(READ_WHEN, k, seen)}
    return apply_overrides(base, {**plain, **read, **method.as_dict()}, where)


def runs(study: Study, scale: str, seed: int = 0) -> list[tuple[Arm, Arm, Run]]:
    """(variant, method, run) for every cell, methods outermost (FIFO of every variant first).

    A cell whose config equals an earlier cell's is that cell's run (trained once, read by
    both): FIFO under every kernel width of ``kernel-width``. Every config is built here, so a
    bad override fails before any work; a variant none of whose settings any cell reads is
    refused."""
    if scale not in STUDY_SCALES:
        raise ValueError(f"unknown study scale {scale!r}; choose from {sorted(STUDY_SCALES)}")
    base = profile_config(STUDY_SCALES[scale].base(seed), study.profile)
    more = dict(study.trials)
    for cell, count in more.items():
        if count < base.trials:
            raise ValueError(
                f"cell {cell!r}: {count} trials is fewer than the {scale} scale's {base.trials}"
            )
    built = [
        (variant, method, _cell_config(base, variant, method))
        for method in study.methods
        for variant in study.variants
    ]
    # a run shared by cells (equal configs) has the most trials any of them asks
    count: dict[TrainConfig, int] = {}
    for variant, method, config in built:
        asked = more.get(f"{variant.name}/{method.name}", config.trials)
        count[config] = max(count.get(config, config.trials), asked)
    cells = []
    first_of: dict[TrainConfig, Run] = {}
    for variant, method, config in built:
        extended = dataclasses.replace(config, trials=count[config])
        run = first_of.setdefault(
            config, Run(f"{variant.name}/{method.name}", method.label, extended)
        )
        cells.append((variant, method, run))
    for variant in study.variants:
        unread = {k for k, _ in variant.overrides if k in READ_WHEN} - {
            k
            for v, m, run in cells
            if v is variant
            for k, _ in variant.overrides
            if k in READ_WHEN and READ_WHEN[k][1](run.config)
        }
        if unread:
            key = sorted(unread)[0]
            raise ValueError(
                f"variant {variant.name!r}: no method of study {study.name!r} reads {key!r} "
                f"(read only with {READ_WHEN[key][0]})"
            )
    return cells


def plan(study: Study, scale: str, seed: int = 0) -> list[Job]:
    """Every job of the study: each run split into trial batches."""
    batch = STUDY_SCALES[scale].trial_batch
    held = {run.name: run for _, _, run in runs(study, scale, seed)}  # each run once
    return [
        Job(run, first, min(first + batch, run.config.trials))
        for run in held.values()
        for first in range(0, run.config.trials, batch)
    ]


def read_study_file(out: str | os.PathLike) -> dict[str, Any]:
    """What a study directory holds (``study.json``); ValueError if absent or damaged."""
    return read_checked(
        Path(out) / "study.json",
        STUDY_FORMAT,
        STUDY_VERSION,
        "study",
        lambda held: (
            held.get("scale") in STUDY_SCALES
            and isinstance(held.get("seed"), int)
            and isinstance(held.get("study"), dict)
        ),
    )


def stored_study(out: str | os.PathLike) -> tuple[Study, str, int]:
    """(study, scale, seed) recorded in a study directory."""
    held = read_study_file(out)
    data = held["study"]
    try:
        variants = {v["name"]: v["overrides"] for v in data["variants"]}
        methods = {m["name"]: m["overrides"] for m in data["methods"]}
        labels = {a["name"]: a["label"] for a in data["variants"] + data["methods"]}
    except (KeyError, TypeError) as error:
        raise ValueError(f"{out}/study.json is damaged: {error}") from error
    study = study_from_dict(
        {
            "name": data.get("name"),
            "profile": data.get("profile"),
            "variants": variants,
            "methods": methods,
            "trials": data.get("trials", {}),
        },
        f"{out}/study.json",
    )
    relabel = lambda arms: tuple(dataclasses.replace(a, label=labels[a.name]) for a in arms)  # noqa: E731
    study = dataclasses.replace(
        study, variants=relabel(study.variants), methods=relabel(study.methods)
    )
    return study, held["scale"], held["seed"]


def execute(
    study: Study,
    scale: str,
    out: str | os.PathLike,
    seed: int = 0,
    backend: Backend = "local",
    progress: bool = True,
    address: str | None = None,
    workers: int | Literal["auto"] = 1,
) -> dict[str, float]:
    """Run every unfinished job of ``study`` into ``out`` (resuming); refuses a directory that
    holds another study, scale or seed. Returns {"done", "ran", "seconds"}."""
    out = Path(out)
    if (out / "study.json").exists():  # the same study may change (cells kept by config)
        held = read_study_file(out)
        kept = {  # cells extended earlier stay extended unless extended again
            cell: count
            for cell, count in held["study"].get("trials", {}).items()
            if cell not in dict(study.trials) and cell in study.cells
        }
        if kept:
            study = extend(study, kept)
        same = (held["study"].get("name"), held["scale"], held["seed"]) == (
            study.name,
            scale,
            seed,
        )
        if not same:
            raise ValueError(
                f"{out} holds study {held['study'].get('name')!r} at scale {held['scale']!r}, "
                f"seed {held['seed']}; use another --out for {study.name!r} at scale "
                f"{scale!r}, seed {seed}"
            )

    jobs = plan(study, scale, seed)
    record = {
        "format": STUDY_FORMAT,
        "version": STUDY_VERSION,
        "scale": scale,
        "seed": seed,
        "study": study.to_dict(),
    }

    def write_record() -> None:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "study.json", record)

    side = reference_tasks(jobs, out, seed)
    return execute_jobs(jobs, out, backend, progress, address, workers, write_record, side)
