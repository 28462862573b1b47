"""The README's commands work as written in a fresh shell after the setup line: a bare
``swarmplan`` needs the venv activated first, since setup installs into ``.venv`` only."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _bash_lines() -> list[str]:
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def test_the_first_two_commands_set_up_then_run() -> None:
    first, second = _bash_lines()[:2]
    assert first.startswith("./scripts/setup.sh && .venv/bin/swarmplan demo")
    assert second.startswith("./scripts/setup.sh && .venv/bin/python -m pytest")


def test_a_bare_swarmplan_comes_after_the_venv_is_activated() -> None:
    lines = _bash_lines()
    bare = [k for k, line in enumerate(lines) if re.match(r"^(taskset -c \d+ )?swarmplan\b", line)]
    assert bare, "the README shows no swarmplan command"
    activate = [
        k for k, line in enumerate(lines) if re.match(r"^(\.|source) \.venv/bin/activate\b", line)
    ]
    assert activate and activate[0] < bare[0], (
        f"README line {lines[bare[0]]!r} runs swarmplan before any `. .venv/bin/activate`"
    )
