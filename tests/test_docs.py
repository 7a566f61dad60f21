"""Every ```python block of the README and docs/ runs as written: the blocks of one section
(under one ``## `` heading) share state, so a reader who copies one section needs nothing from
another."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from retain import cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Top-level modules of the optional extras (retain[sb3], retain[ray]).
OPTIONAL_EXTRAS = {"stable_baselines3", "torch", "ray"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    sections = re.split(r"^## ", page.read_text(), flags=re.M)
    monkeypatch.chdir(tmp_path)  # examples may write files
    missing = set()
    for section in sections:
        namespace: dict = {}  # each section's blocks stand on their own
        for block in re.findall(r"```python\n(.*?)```", section, flags=re.S):
            _run_block(
                block, f"{page.name}, section {section.splitlines()[0]!r}", namespace, missing
            )
    if missing:
        pytest.skip(f"blocks needing {sorted(missing)} not run: that extra is not installed")


def _run_block(block: str, where: str, namespace: dict, missing: set) -> None:
    """Run ``block`` in ``namespace``; a block needing an optional extra that is not installed
    adds it to ``missing`` instead."""
    try:
        exec(compile(block, where, "exec"), namespace)
    except ModuleNotFoundError as error:  # a block that shows an optional extra
        if error.name.split(".")[0] not in OPTIONAL_EXTRAS:
            raise
        missing.add(error.name.split(".")[0])


def test_api_reference_is_current():
    pytest.importorskip("stable_baselines3", reason="the reference documents the sb3 extra too")
    result = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "make_api.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr


def test_every_public_name_has_a_docstring():
    pytest.importorskip("stable_baselines3", reason="the reference documents the sb3 extra too")
    import importlib

    sys.path.insert(0, str(ROOT / "docs"))
    try:
        make_api = importlib.import_module("make_api")
    finally:
        sys.path.pop(0)
    missing = []
    for module_name, _ in make_api.SECTIONS:
        module = importlib.import_module(module_name)
        for name in module.__all__:
            obj = getattr(module, name)
            if callable(obj) and not (obj.__doc__ or "").strip():
                missing.append(f"{module_name}.{name}")
    assert not missing, missing


def _help(sub: str, capsys) -> str:
    """What `retain <sub> --help` prints (in this process: a subprocess per subcommand took a
    minute of JAX imports)."""
    with pytest.raises(SystemExit) as exit_info:
        cli.main([sub, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


def test_cli_page_uses_only_real_subcommands_and_options(capsys, monkeypatch):
    """Every `retain <subcommand> --option` in docs/cli.md appears in that subcommand's help."""
    monkeypatch.setenv("COLUMNS", "200")
    # a command line, not a printed message ("retain train: ...")
    lines = re.findall(
        r"^retain (\w+)(?!\w|:)(.*)$", (ROOT / "docs" / "cli.md").read_text(), flags=re.M
    )
    assert {sub for sub, _ in lines} == set(cli.COMMANDS)  # every subcommand is shown
    helps: dict[str, str] = {}
    for sub, rest in lines:
        if sub not in helps:
            helps[sub] = _help(sub, capsys)
            assert "usage: retain" in helps[sub], sub
        for option in re.findall(r"--[\w.-]+", rest.split("#")[0]):
            assert option in helps[sub], f"retain {sub} has no option {option}"
