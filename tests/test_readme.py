"""The README's Quickstart stays true: two commands, the set-up script they call does what they say,
and CI calls the README's test command and nothing else."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def quickstart_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block, "the Quickstart has no sh code block"
    return [line.split("#", 1)[0].strip() for line in block.group(1).splitlines() if line.strip()]


def test_quickstart_is_two_commands() -> None:
    cmds = quickstart_commands()
    assert cmds == ["./setup.sh demo", "./setup.sh test"]
    assert (REPO / "README.md").read_text().index("## Quickstart") < 400  # the README starts with it


def test_ci_runs_exactly_the_readme_test_command() -> None:
    lines = [ln.strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()
             if ln.strip() and not ln.strip().startswith("#")]
    assert lines[-1] == quickstart_commands()[1]


def test_setup_script_is_valid_and_knows_both_jobs() -> None:
    script = REPO / "setup.sh"
    subprocess.run(["sh", "-n", str(script)], check=True)
    text = script.read_text()
    assert "fusionkit demo" in text and "pytest" in text and "libusb-1.0-0" in text
    assert ".venv" in text


def test_setup_installs_once_and_again_only_when_pyproject_changes(tmp_path: Path) -> None:
    """Run the real setup.sh against a fake venv whose python logs every call it gets."""
    import shutil

    work = tmp_path / "repo"
    (work / "plugins_contrib" / "p").mkdir(parents=True)
    shutil.copy(REPO / "setup.sh", work / "setup.sh")
    shutil.copy(REPO / "pyproject.toml", work / "pyproject.toml")
    (work / "plugins_contrib" / "p" / "pyproject.toml").write_text("[project]\nname = 'p'\n")
    bindir = work / ".venv" / "bin"
    bindir.mkdir(parents=True)
    log = tmp_path / "calls.log"
    for name in ("python", "fusionkit"):
        exe = bindir / name
        exe.write_text(f"#!/bin/sh\necho {name} \"$@\" >> {log}\n")
        exe.chmod(0o755)

    def setup() -> list[str]:
        log.write_text("")
        r = subprocess.run(["sh", str(work / "setup.sh"), "setup"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        return [ln for ln in log.read_text().splitlines() if "-m pip install" in ln]

    first = setup()
    assert any("-e .[test]" in ln and "-e plugins_contrib/p/" in ln for ln in first), first
    assert setup() == []  # done already: quick, nothing reinstalled
    (work / "pyproject.toml").write_text((work / "pyproject.toml").read_text() + "\n# changed\n")
    assert setup() != []
