"""The equivalence check of a numerics version bump (docs/protocol.md, "The numerics version").

Runs all nine paper configurations at quick scale with 30 trials (10 x 300 episodes per job)
under the old numerics and then under the new, back to back on this machine, each side from its
own source tree (``git archive`` of a revision) in its own processes, with the compile cache
off so that both sides compile everything. Then compares, in this process:

  * every configuration's final task and generalization mean (last 10% of evaluations): the
    difference against each side's own 90% t-interval half-width;
  * every claim's verdict (one-sided tests at p < 0.05, as ``retain reproduce`` decides them);
  * the wall time of each configuration's jobs and of each whole side.

and writes the report (markdown) with its verdict table::

    .venv/bin/python benchmarks/numerics_equivalence.py --old f288d97 --new HEAD \\
        --out runs/numerics-v2 --report docs/numerics/v2.md [--workers 2] [--trials 30]

A side already finished in ``--out`` is kept (its jobs resume like any sweep), so an
interrupted check is rerun with the same command; delete ``--out`` to time both sides afresh.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

SIDE_SCRIPT = r"""
import dataclasses, json, sys, time
from pathlib import Path
from retain.experiments import figures, jobs, sweep
trials, out, workers, scale = int(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
names = set(sys.argv[5].split(","))
figures.SCALE_SPECS[scale] = dataclasses.replace(figures.SCALE_SPECS[scale], trials=trials)
began = time.perf_counter()
chosen = [j for j in jobs.plan("all", scale) if j.run.name in names]
sweep.execute_jobs(chosen, out, workers=workers, side=sweep.reference_tasks(chosen, out, 0))
from retain.numerics import NUMERICS_VERSION, fingerprint_id
print(json.dumps({"seconds": time.perf_counter() - began, "version": NUMERICS_VERSION,
                  "fingerprint": fingerprint_id()}))
"""


def source_tree(revision: str, into: Path) -> Path:
    """``src/`` of ``revision`` extracted under ``into`` (once); returns the src directory."""
    src = into / "src"
    if not src.is_dir():
        into.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "archive", "--format=tar", revision, "src"], capture_output=True, check=True
        ).stdout
        tar_path = into / "src.tar"
        tar_path.write_bytes(archive)
        with tarfile.open(tar_path) as tar:
            tar.extractall(into, filter="data")
        tar_path.unlink()
    return src


def run_side(
    revision: str, out: Path, trials: int, workers: int, scale: str, names: list[str]
) -> dict:
    """Train the configurations ``names`` with ``revision``'s code; returns its timing record."""
    record_path = out / "side.json"
    if record_path.is_file():
        return json.loads(record_path.read_text())
    src = source_tree(revision, out / "code")
    env = {**os.environ, "PYTHONPATH": str(src.resolve()), "RETAIN_COMPILE_CACHE": "off"}
    command = [
        sys.executable,
        "-c",
        SIDE_SCRIPT,
        str(trials),
        str(out / "sweep"),
        str(workers),
        scale,
        ",".join(names),
    ]
    printed = subprocess.run(command, env=env, check=True, stdout=subprocess.PIPE, text=True)
    record = json.loads(printed.stdout.strip().splitlines()[-1])
    commit = subprocess.run(
        ["git", "rev-parse", "--short", revision], capture_output=True, text=True, check=True
    ).stdout.strip()
    record = {**record, "revision": revision, "commit": commit}
    tmp = record_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(record_path)
    return record


def compare(out: Path, trials: int, scale: str, compared: list[str], shared: list[str]) -> dict:
    """Final means, intervals, claims and times of both sides (read with this checkout); the
    ``shared`` configurations, trained once, count on both sides."""
    from retain.experiments import figures, stats
    from retain.experiments.jobs import collect
    from retain.experiments.report import claims
    from retain.intervals import mean_ci

    figures.SCALE_SPECS[scale] = dataclasses.replace(figures.SCALE_SPECS[scale], trials=trials)
    named = {}
    for figure in ("fig3", "fig4", "fig5"):
        for r in figures.runs(figure, scale):
            named.setdefault(r.name, r)
    rows, results = [], {"old": {}, "new": {}}
    for name in shared:
        results["old"][name] = results["new"][name] = collect(named[name], out / "shared/sweep")
    for name in compared:
        r = named[name]
        row = {"name": name, "label": r.label}
        for side, root in (("old", out / "old"), ("new", out / "new")):
            result = collect(r, root / "sweep")
            results[side][name] = result
            row[f"{side}_seconds"] = result.seconds  # its jobs' seconds, summed
            for measure in ("task", "generalization"):
                mean, half = mean_ci(stats.final(getattr(result, measure)))
                row[f"{side}_{measure}"] = (mean, half)
        for measure in ("task", "generalization"):
            (a, ha), (b, hb) = row[f"old_{measure}"], row[f"new_{measure}"]
            row[f"{measure}_within"] = bool(abs(b - a) < min(ha, hb))
        rows.append(row)
    verdicts = []
    old_claims = {c.key: c for c in claims(results["old"])}  # those whose runs are all here
    for c in claims(results["new"]):
        o = old_claims[c.key]
        verdicts.append(
            {
                "key": c.key,
                "old": o.supported,
                "new": c.supported,
                "old_p": o.p_value,
                "new_p": c.p_value,
            }
        )
    return {"rows": rows, "claims": verdicts}


def render(
    old_side: dict, new_side: dict, found: dict, trials: int, shared: list[str], why: str
) -> str:
    """The report's markdown."""
    lines = [
        f"# Numerics version {new_side['version']}: the equivalence check",
        "",
        f"Old: numerics version {old_side['version']} (commit {old_side['commit']}); new: "
        f"version {new_side['version']} (commit {new_side['commit']}). Same machine "
        f"(`{new_side['fingerprint']}`), back to back, the compile cache off on both sides. "
        f"The paper's configurations at quick scale with {trials} trials "
        "(300 episodes, ε decayed to 0.05 by episode 225; the same seed, so the same trial "
        "keys). Written by `benchmarks/numerics_equivalence.py`.",
        "",
    ]
    if shared:
        lines += [
            f"Trained once, with the new code, and counted on both sides: {', '.join(shared)}. "
            + why,
            "",
        ]
    lines += [
        "## Verdict",
        "",
    ]
    rows, verdicts = found["rows"], found["claims"]
    inside = sum(r["task_within"] + r["generalization_within"] for r in rows)
    same = sum(v["old"] == v["new"] for v in verdicts)
    lines += [
        "| check | result |",
        "| --- | --- |",
        f"| every claim's verdict unchanged | {same} of {len(verdicts)} "
        f"{'(pass)' if same == len(verdicts) else '(FAIL)'} |",
        f"| final means within their 90% half-width | {inside} of {2 * len(rows)} "
        f"{'(pass)' if inside == 2 * len(rows) else '(see the table)'} |",
        f"| whole run, new / old wall time | {new_side['seconds']:.0f} s / "
        f"{old_side['seconds']:.0f} s = {new_side['seconds'] / old_side['seconds']:.2f} |",
        "",
        "## Claims",
        "",
        "| claim | old | p (old) | new | p (new) |",
        "| --- | --- | --- | --- | --- |",
    ]
    word = {True: "supported", False: "not supported"}
    for v in verdicts:
        lines.append(
            f"| {v['key']} | {word[v['old']]} | {v['old_p']:.3g} | {word[v['new']]} | "
            f"{v['new_p']:.3g} |"
        )
    lines += [
        "",
        "## Final performance and job times",
        "",
        "Mean ± 90% t-interval half-width over the trials; Δ = new - old; ✓ when |Δ| is below "
        "both half-widths. Seconds: the configuration's jobs (training and evaluation, compile "
        "included), summed.",
        "",
        "| configuration | task old | task new | Δ | generalization old | generalization new "
        "| Δ | s old | s new | new/old |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        cells = [r["label"]]
        for measure in ("task", "generalization"):
            (a, ha), (b, hb) = r[f"old_{measure}"], r[f"new_{measure}"]
            mark = "✓" if r[f"{measure}_within"] else "✗"
            cells += [f"{a:.3f} ± {ha:.3f}", f"{b:.3f} ± {hb:.3f}", f"{b - a:+.3f} {mark}"]
        so, sn = r["old_seconds"], r["new_seconds"]
        cells += [f"{so:.0f}", f"{sn:.0f}", f"{sn / so:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", required=True, help="revision of the old numerics")
    parser.add_argument("--new", default="HEAD", help="revision of the new numerics")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--report", type=Path, help="where to write the markdown report")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scale", default="quick", help="quick; smoke tries the script out")
    parser.add_argument(
        "--compare",
        default="fifo,hypothetical-a0.5,hypothetical-a1,fig4-passive,tde,dual-b0.25,dual-b0.5,"
        "dual-b0.75,fifo-4000",
        help="configurations trained on both sides (default: all nine)",
    )
    parser.add_argument(
        "--shared", default="", help="configurations trained once (new code), for the claims"
    )
    parser.add_argument("--why", default="", help="why the shared ones need no comparison")
    args = parser.parse_args()
    compared = [n for n in args.compare.split(",") if n]
    shared = [n for n in args.shared.split(",") if n]
    sides = {}
    plan = [("old", args.old, compared), ("new", args.new, compared)]
    for side, revision, names in plan + ([("shared", args.new, shared)] if shared else []):
        began = time.perf_counter()
        print(f"{side}: {revision}, {', '.join(names)}", flush=True)
        sides[side] = run_side(
            revision, args.out / side, args.trials, args.workers, args.scale, names
        )
        print(f"{side}: done in {time.perf_counter() - began:.0f} s", flush=True)
    found = compare(args.out, args.trials, args.scale, compared, shared)
    text = render(sides["old"], sides["new"], found, args.trials, shared, args.why)
    print(text)
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.report.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(args.report)
        (args.report.with_suffix(".json")).write_text(
            json.dumps({"old": sides["old"], "new": sides["new"], **found}, indent=2)
        )


if __name__ == "__main__":
    main()
