"""The `retain` command line."""

from __future__ import annotations

import pytest

from retain import cli


def test_rollout_runs_and_reports(capsys):
    results = cli.rollout(cli.RolloutConfig(episodes=1, controllers=("zero", "hold")))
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


def test_ctrl_c_exits_130_with_a_message_not_a_traceback(monkeypatch, capsys):
    def interrupted(command):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, "train", (cli.TrainCommand, interrupted))
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train"])
    assert exit_info.value.code == 130
    err = capsys.readouterr().err
    assert "retain: interrupted" in err and "Traceback" not in err
