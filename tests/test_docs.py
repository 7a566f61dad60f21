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
#: Top-level modules of the optional extras (sb3, ray, flashbax, torchrl, sbx).
OPTIONAL_EXTRAS = {"stable_baselines3", "torch", "ray", "flashbax", "torchrl", "tensordict", "sbx"}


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
    for extra in ("stable_baselines3", "flashbax", "torchrl"):
        pytest.importorskip(extra, reason="the reference documents the integrations' extras too")
    result = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "make_api.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr


def test_every_public_name_has_a_docstring():
    for extra in ("stable_baselines3", "flashbax", "torchrl"):
        pytest.importorskip(extra, reason="the reference documents the integrations' extras too")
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


#: Every Markdown page of the project: the README, docs/, the committed studies' reports
#: (studies/), examples/ and benchmarks/.
MARKDOWN = sorted(
    path
    for pattern in (
        "*.md",
        "docs/**/*.md",
        "studies/**/*.md",
        "examples/**/*.md",
        "benchmarks/**/*.md",
    )
    for path in ROOT.glob(pattern)
)


def _prose(text: str) -> str:
    """``text`` without its fenced code blocks (a ``# comment`` in a block is not a heading)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)


def _anchors(page: Path) -> set[str]:
    """The anchors GitHub gives ``page``'s headings: lower case, punctuation dropped, spaces to
    hyphens, a repeated heading numbered ``-1``, ``-2``..."""
    anchors: set[str] = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *#* *$", _prose(page.read_text()), flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        anchor, n = slug, 0
        while anchor in anchors:
            n += 1
            anchor = f"{slug}-{n}"
        anchors.add(anchor)
    return anchors


def _broken_links(pages: list[Path]) -> tuple[list[str], int]:
    """(the broken relative links of ``pages``, how many relative links they hold): a link is
    broken when its file does not exist, or when its ``#anchor`` is no heading of that page."""
    broken, count = [], 0
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)(?: \"[^\"]*\")?\)", _prose(page.read_text())):
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            count += 1
            path, _, anchor = target.partition("#")
            linked = (page.parent / path).resolve() if path else page
            where = f"{page.name}: ({target})"
            if not linked.exists():
                broken.append(f"{where}: no {path}")
            elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
                broken.append(f"{where}: no heading #{anchor} in {linked.name}")
    return broken, count


def test_every_link_between_pages_leads_somewhere():
    """Every relative link of every page names a file that exists and, after a ``#``, a heading
    of that page (GitHub's anchor)."""
    broken, count = _broken_links(MARKDOWN)
    assert count > 100  # the pages link to each other (a pattern that found none would pass)
    assert not broken, "\n".join(broken)


def test_the_link_check_finds_a_missing_page_and_a_missing_heading(tmp_path):
    (tmp_path / "a.md").write_text("# A page\n\n## Two words\n\n```\n# not a heading\n```\n")
    assert _anchors(tmp_path / "a.md") == {"a-page", "two-words"}
    (tmp_path / "b.md").write_text("## Same\n## Same\n## `code`: x.py\n")
    assert _anchors(tmp_path / "b.md") == {"same", "same-1", "code-xpy"}
    (tmp_path / "c.md").write_text(
        "[ok](a.md#two-words) [ok](#here) [web](https://x.org/y) ![img](b.md)\n"
        "[gone](nowhere.md) [wrong](a.md#not-a-heading) [code](a.md#not-a-heading-1)\n"
        "## Here\n```\n[in a block](nowhere.md)\n```\n"
    )
    broken, count = _broken_links([tmp_path / "c.md"])
    assert count == 6
    assert broken == [
        "c.md: (nowhere.md): no nowhere.md",
        "c.md: (a.md#not-a-heading): no heading #not-a-heading in a.md",
        "c.md: (a.md#not-a-heading-1): no heading #not-a-heading-1 in a.md",
    ]


def test_the_readmes_claims_table_is_what_the_committed_studies_decide():
    """README.md's table between its markers is tools/claims_table.py's output on the committed
    studies: a re-rendered study or a changed test shows up here, not as a stale README."""
    text = (ROOT / "README.md").read_text()
    held = re.search(r"<!-- claims table:[^\n]*-->\n(.*?)<!-- end of claims table -->", text, re.S)
    assert held, "README.md lacks the claims table's markers"
    found = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "claims_table.py")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert held.group(1) == found
