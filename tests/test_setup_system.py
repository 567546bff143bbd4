"""scripts/setup_system.sh: silent when everything is there, one line when it cannot install."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "setup_system.sh"


def run(
    *args: str, env: dict[str, str] | None = None, user: bool = False
) -> subprocess.CompletedProcess:
    cmd = ["bash", str(SCRIPT), *args]
    if user:  # an unprivileged user without sudo (nobody)
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    return subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, timeout=60
    )


def test_nothing_to_do_is_silent() -> None:
    if not Path("/usr/bin/chromium").exists():
        pytest.skip("chromium is not installed here: the script would install it")
    done = run("test")
    assert done.returncode == 0 and done.stdout == "" and done.stderr == ""


def test_unknown_mode_is_a_usage_error() -> None:
    done = run("everything")
    assert done.returncode == 2 and "usage:" in done.stderr


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None, reason="needs root to become nobody"
)
def test_without_root_or_sudo_it_names_the_command_in_one_line() -> None:
    # PYTHON=true: the venv check passes (nobody cannot read this venv's interpreter)
    done = run("test", env={"CHROMIUM": "/nonexistent/chromium", "PYTHON": "true"}, user=True)
    assert done.returncode == 1 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "sudo apt-get install -y" in lines[0] and "chromium chromium-driver" in lines[0]
    # `run` does not need the browser
    done = run("run", env={"CHROMIUM": "/nonexistent/chromium", "PYTHON": "true"}, user=True)
    assert done.returncode == 0, done.stderr
