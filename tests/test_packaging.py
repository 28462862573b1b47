"""Packaging and test-runner settings a new user meets at setup (issue 13's rough edges): the
licence is an SPDX string, so setuptools does not warn that a TOML-table licence is deprecated
(it stops building after 2027-02-18), and pytest's options keep its "N passed" summary line."""

from __future__ import annotations

import tomllib
from pathlib import Path

PYPROJECT = tomllib.loads(
    (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8")
)


def test_the_licence_is_an_spdx_string_for_a_setuptools_that_reads_it() -> None:
    lic = PYPROJECT["project"]["license"]
    assert isinstance(lic, str) and lic.strip(), (
        f"project.license must be an SPDX string, not {lic!r}"
    )
    requires = " ".join(PYPROJECT["build-system"]["requires"])
    assert "setuptools>=77" in requires.replace(" ", ""), (
        requires
    )  # SPDX strings need setuptools 77


def test_pytest_options_keep_the_summary_line() -> None:
    opts = PYPROJECT["tool"]["pytest"]["ini_options"].get("addopts", "")
    words = opts.split() if isinstance(opts, str) else list(opts)
    assert not {"-q", "--quiet", "-qq"} & set(words), (
        f"addopts {opts!r} hides pytest's 'N passed' line"
    )
