"""The committed studies (studies) still read: every results directory's config.json
loads under this version of the config format (version-1 dicts converted), the paper-settings
benchmark finds every one of its jobs done, so a rerun resumes with 0 jobs, and `retain report`
re-renders every study to the report committed with it."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from retain.cli import main
from retain.engine.config import CONFIG_VERSION, TrainConfig
from retain.experiments.benchmark import cells, jobs_of, read_benchmark_file, stored_benchmark
from retain.experiments.jobs import is_done

STUDIES = Path(__file__).resolve().parents[1] / "studies"


def test_every_committed_config_loads_and_round_trips():
    paths = sorted(STUDIES.rglob("config.json"))
    assert len(paths) > 100  # the studies are there
    agents, needs_an_extra = set(), 0
    for path in paths:
        data = json.loads(path.read_text())
        # written before version 2 (converted) or under this version (the trials added later)
        assert data.get("version", 1) in (1, CONFIG_VERSION), path
        try:
            config = TrainConfig.from_dict(data)
        except (ImportError, ValueError) as error:
            if "pip install 'retain[" not in str(error):
                raise
            needs_an_extra += 1  # a gymnax or Brax task, its extra not installed (core suite)
            continue
        again = config.to_dict()
        assert again["version"] == CONFIG_VERSION
        assert TrainConfig.from_dict(json.loads(json.dumps(again))) == config, path
        agents.add(config.agent)
    assert needs_an_extra < len(paths) / 2
    assert agents == {"ddpg", "td3", "sac"}


def test_a_version_1_td3_config_keeps_the_paper_learner_it_ran():
    config = TrainConfig.from_dict({"agent": "td3", "ddpg": {"batch_size": 32}})
    assert config.td3.batch_size == 32
    assert config.td3.actor_hidden == (50, 50) and config.td3.critic_state_hidden == 50
    assert config.td3.learning_starts == 0 and config.td3.updates_per_episode == 100
    assert config.ddpg == TrainConfig().ddpg
    with pytest.raises(ValueError, match="version 3"):
        TrainConfig.from_dict({"format": "retain.train-config", "version": 3})
    with pytest.raises(ValueError, match="not a TrainConfig dict"):
        TrainConfig.from_dict({"format": "retain.sweep", "version": 2})


@pytest.mark.slow
def test_the_committed_benchmark_finds_every_job_done():
    pytest.importorskip("gymnax", reason="the committed benchmark has gymnax cells")
    out = STUDIES / "benchmark-quick"
    spec, _, seed = stored_benchmark(out)
    jobs = jobs_of(cells(spec, seed), spec)
    assert {job.run.config.agent for job in jobs} == {"ddpg", "td3", "sac"}
    undone = [job.run.name for job in jobs if not is_done(job, out)]
    assert not undone, undone[:5]


#: Report lines that say when (and how fast) a report was rendered, not what it found.
_WHEN = re.compile(r"Generated \d{4}-\d\d-\d\d \d\d:\d\d by|Report rendered in \d+ s")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in STUDIES.iterdir() if p.is_dir()))
def test_every_committed_study_re_renders_to_its_committed_report(name, tmp_path, capsys):
    """`retain report` on a copy writes the committed report again, line for line but for the
    rendering's date and time: the results, their configs (format 1, converted) and the jobs'
    own numerics (not this machine's) all read back. A deliberate change of a report's layout
    re-renders the committed ones (`retain report studies/NAME`) in the same commit."""
    if (STUDIES / name / "benchmark.json").exists():  # the record only: cells need the extras
        tasks = read_benchmark_file(STUDIES / name)["spec"]["tasks"]
        for extra in sorted({t.split("/")[0] for t in tasks if "/" in t}):
            pytest.importorskip(extra, reason=f"the committed benchmark has {extra} cells")
    copy = tmp_path / name
    shutil.copytree(STUDIES / name, copy)
    main(["report", str(copy)])
    reports = [f for f in ("report.md", "study.md", "benchmark.md") if (copy / f).exists()]
    assert reports, "no report written"
    for report in reports:
        want, got = ((d / report).read_text().splitlines() for d in (STUDIES / name, copy))
        assert len(got) == len(want), report
        for line_want, line_got in zip(want, got, strict=True):
            if not (_WHEN.search(line_want) and _WHEN.search(line_got)):
                assert line_got == line_want, report
