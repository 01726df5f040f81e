"""The README's install and test commands are the ones CI runs, and its commands parse."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from quav_sitl import cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _block_after(heading: str) -> str:
    section = README.split(f"## {heading}\n", 1)[1]
    return re.search(r"```sh\n(.*?)```", section, re.S).group(1).strip()


def test_ci_runs_exactly_the_readme_install_and_test_commands() -> None:
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for heading in ("Install", "Test"):
        command = _block_after(heading)
        marker = ci.index(f"# README: {heading.lower()}")
        following = [line for line in ci[marker + 1 :] if line and not line.startswith(("#", "set "))]
        assert following[0] == command, f"README {heading} command differs from .ci/run"


def test_ci_installs_pinned_torch_first() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    assert ci.index("torch==2.13.0") < ci.index("# README: install")


@pytest.mark.parametrize("line", [m for m in re.findall(r"`(quav [^`]+)`", README) if "{" not in m])
def test_every_quav_command_in_the_readme_parses(line: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = shlex.split(line)[1:]
    name = argv[0] if argv and not argv[0].startswith("-") else None
    if name is None:
        return
    assert name in {c.name for c in cli.SUBCOMMANDS}, f"README names an unknown command: {line}"
    with pytest.raises(SystemExit) as info:
        cli.main([*argv, "--help"])
    assert info.value.code == 0, capsys.readouterr().err
