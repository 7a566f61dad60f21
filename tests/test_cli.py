"""The `retain` command line."""

from __future__ import annotations

import re

import pytest

from retain import cli


def test_rollout_runs_and_reports(capsys):
    results = cli.rollout.rollout(cli.RolloutConfig(episodes=1, controllers=("zero", "hold")))
    assert set(results) == {"zero", "hold"}
    task, _ = results["zero"]
    assert task == pytest.approx(-3.5)  # zero currents leave the ball at 0: -100 * 0.035
    out = capsys.readouterr().out
    assert "task reward/step" in out and "steps/s" in out


def test_main_dispatches_subcommand(capsys):
    cli.main(["rollout", "--episodes", "1", "--controllers", "zero"])
    assert "zero" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [["rollout", "--episodes", "0"], ["rollout", "--controllers", "magic"], ["nonsense"]],
)
def test_bad_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert captured.err or captured.out


@pytest.mark.parametrize(
    ("argv", "what", "hint"),
    [
        # a typo: tyro's 21-line box before; the closest option as the hint now
        (["train", "--memry", "fifo"], "Unrecognized options: --memry", "did you mean --memory?"),
        (["train", "--episodes", "abc"], "Error parsing --episodes", ""),
        # a value the config refuses, found while parsing
        (["train", "--memory", "fifo", "--beta", "0.5"], "would ignore beta", ""),
        (["train", "--profile", "authors-code", "--capacty", "9"], "--capacty", "--capacity"),
        (["trian"], "Unrecognized options: trian", "available subcommands: train,"),
        # found past parsing: the same style, under the command's own name
        (["report", "/nonexistent/reproduction"], "holds no retain reproduction", ""),
        (["export", "/nonexistent/result", "--out", "/tmp/x.csv"], "/nonexistent/result", ""),
    ],
)
def test_every_usage_error_is_one_line_and_a_hint_under_the_commands_name(argv, what, hint, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    lines = err.rstrip("\n").split("\n")
    prog = "retain train" if argv[0] == "train" else "retain" if argv[0] == "trian" else None
    prog = prog or f"retain {argv[0]}"
    assert len(lines) == 2, err
    assert lines[0].startswith(f"{prog}: ") and what in lines[0], err
    assert hint in lines[1] and lines[1].endswith(f"see {prog} --help"), err
    assert not any(c in err for c in "╭│╰"), err


def test_train_help_shows_the_common_options_first_and_the_rest_in_groups(capsys, monkeypatch):
    # before: 192 lines, the JMLR and simulator options among the common ones
    monkeypatch.setenv("COLUMNS", "80")  # one column of boxes (wider: side by side)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    # each box's title ("╭─ jmlr options ──╮", or " jmlr options" where stdout is not UTF-8)
    titles = list(re.finditer(r"^(?:╭─ | )((?:\w+ )?options)\b", out, flags=re.M))
    ends = [t.start() for t in titles[1:]] + [len(out)]
    sections = {t.group(1): out[t.start() : end] for t, end in zip(titles, ends, strict=True)}
    common, jmlr, advanced = (sections[k] for k in ("options", "jmlr options", "advanced options"))
    for flag in ("--memory", "--beta", "--capacity", "--trials", "--episodes", "--task", "--out"):
        assert flag in common, flag
    for flag in ("--rank-alpha", "--is-beta", "--fis-reuse", "--synthetic"):
        assert flag in jmlr and flag not in common, flag
    for flag in ("--kde-c", "--coil-origin", "--rail-penalty", "--reward-scale", "--passive"):
        assert flag in advanced and flag not in common, flag
    # every TrainConfig field but the Python-only layout has its flag, named as before; a
    # registered agent's options are --agent-option FIELD=VALUE
    import dataclasses

    from retain.engine import TrainConfig

    for field in dataclasses.fields(TrainConfig):
        flag = {"agent_options": "--agent-option"}.get(
            field.name, "--" + field.name.replace("_", "-")
        )
        assert field.name in ("memories", "task_params") or flag in out, flag


def test_a_grouped_flag_reaches_the_config(monkeypatch):
    seen = {}
    monkeypatch.setitem(cli.COMMANDS, "train", (cli.TrainCommand, lambda c: seen.update(c=c)))
    cli.main(["train", "--memory", "expl", "--rank-alpha", "2.5", "--coil-origin", "0.0"])
    config = cli.train_config(seen["c"])
    assert (config.memory, config.rank_alpha, config.coil_origin) == ("expl", 2.5, 0.0)
    assert cli.train_config(cli.train_command(config)) == config


def test_ctrl_c_exits_130_with_a_message_not_a_traceback(monkeypatch, capsys):
    def interrupted(command):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, "train", (cli.TrainCommand, interrupted))
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train"])
    assert exit_info.value.code == 130
    err = capsys.readouterr().err
    assert "retain: interrupted" in err and "Traceback" not in err


def test_report_draws_one_train_runs_curves_and_summary(tmp_path, capsys):
    # before: "retain: error: ... holds no retain reproduction (no readable sweep.json ...)"
    import numpy as np

    from retain.engine import TrainConfig, write_result
    from retain.engine.results import RunResult

    config = TrainConfig(trials=3, episodes=40, eval_every=2, steps=20)
    task = np.linspace(-3.0, -1.0, 21, dtype=np.float32) + np.arange(3)[:, None] * 0.1
    general = task - 0.5
    result = RunResult(config, task, general, np.zeros((3, 40), np.float32), seconds=2.0)
    run = write_result(result, tmp_path / "run")
    cli.main(["report", str(run)])
    out = capsys.readouterr().out
    untrained = next(line for line in out.splitlines() if line.startswith("untrained"))
    final = next(line for line in out.splitlines() if line.startswith("final"))
    assert "-2.900 ±" in untrained and "-3.400 ±" in untrained  # episode 0, mean of 3 trials
    last = task[:, -2:].mean()  # the last 10% of 21 evaluations: 2
    assert f"{last:.3f} ±" in final and f"{last - 0.5:.3f} ±" in final
    assert (run / "learning_curves.png").stat().st_size > 10_000
    assert "![learning curves](learning_curves.png)" in (run / "report.md").read_text()
    from retain.engine import read_result

    assert read_result(run).config == config  # the result itself is untouched


def test_report_compares_train_runs_in_one_figure_and_tests_their_final_scores(tmp_path, capsys):
    """`retain report A B C`: one figure, each run's final scores tested against A's by a
    two-sided Welch test, a difference within the trials' noise called noise-sized."""
    import numpy as np

    from retain.engine import TrainConfig, write_result
    from retain.engine.results import RunResult

    rng = np.random.default_rng(0)

    def written(name, final_task, trials=6, memory="fifo", **fields):
        config = TrainConfig(
            memory=memory, trials=trials, episodes=40, eval_every=4, steps=20, **fields
        )
        task = np.linspace(-3.0, final_task, 11, dtype=np.float32) + np.float32(
            0.05
        ) * rng.standard_normal((trials, 11)).astype(np.float32)
        result = RunResult(config, task, task - 0.5, np.zeros((trials, 40), np.float32), 1.0)
        return write_result(result, tmp_path / name)

    fifo, same, better = written("fifo", -1.0), written("same", -1.0), written("dual", -0.5)
    out = tmp_path / "compared"
    cli.main(["report", str(fifo), str(same), str(better), "--to", str(out)])
    text = capsys.readouterr().out
    assert "same against fifo: task" in text and "noise-sized" in text.split("same against")[1]
    dual_line = next(line for line in text.splitlines() if line.startswith("dual against fifo"))
    assert "task +0.5" in dual_line and "higher (p = " in dual_line
    assert (out / "comparison.png").stat().st_size > 10_000
    report = (out / "comparison.md").read_text()
    assert "| fifo | 6 |" in report and "(the baseline)" in report and "higher" in report

    pendulum = written("pendulum", -1.0, task="pendulum")
    with pytest.raises(SystemExit) as refused:
        cli.main(["report", str(fifo), str(pendulum), "--to", str(out)])
    assert refused.value.code == 2
    assert "must share a task and episode length" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["report", str(fifo), str(tmp_path / "missing"), "--to", str(out)])
    assert "is not a `retain train --out` results directory" in capsys.readouterr().err
