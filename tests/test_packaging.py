"""Packaging metadata: what a fresh ``pip install .`` builds from.

setuptools >= 77 warns that a ``project.license`` TOML table is deprecated
(builds stop being supported by 2027-02-18); an SPDX string needs setuptools
>= 77 in the isolated build environment, so both are checked together.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def _doc() -> dict:
    return tomllib.loads(PYPROJECT.read_text())


def test_license_is_an_spdx_string():
    lic = _doc()["project"]["license"]
    assert isinstance(lic, str) and lic == "MIT"


def test_build_requires_a_setuptools_that_reads_spdx_licenses():
    reqs = _doc()["build-system"]["requires"]
    pins = [re.fullmatch(r"setuptools\s*>=\s*(\d+)(?:\.\d+)*", r.strip()) for r in reqs]
    versions = [int(m.group(1)) for m in pins if m]
    assert versions and versions[0] >= 77, reqs


def test_uvloop_comes_with_the_coordinator_and_the_tests_never_with_the_robots_core():
    """The robot runs on asyncio without it (pmpc.event_loop), so the core does not require it; CI's
    test extra installs it, so both loops are tested."""
    project = _doc()["project"]
    assert not any(r.startswith("uvloop") for r in project["dependencies"])
    for extra in ("coordinator", "all", "test"):
        assert "uvloop>=0.17" in project["optional-dependencies"][extra], extra
