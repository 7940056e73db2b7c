"""The README's quickstart is what a new user runs, and CI must run the same.

The brief asks for exactly two commands (set up + main job, set up + tests)
and for `.ci/run` to run the test command word for word; these checks keep
the two files from drifting apart.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quickstart_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block, "README Quickstart has no ```sh block"
    lines = [ln.split("  #", 1)[0].strip() for ln in block.group(1).splitlines()]
    return [ln for ln in lines if ln]


def test_quickstart_is_exactly_two_commands() -> None:
    cmds = _quickstart_commands()
    assert len(cmds) == 2, cmds
    assert "pmpc demo" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command_verbatim_in_a_fresh_venv() -> None:
    test_cmd = _quickstart_commands()[1]
    ci = (ROOT / ".ci" / "run").read_text()
    ci_lines = [ln.strip() for ln in ci.splitlines()]
    assert test_cmd in ci_lines, f"{test_cmd!r} not a line of .ci/run"
    venv_at = next(i for i, ln in enumerate(ci_lines) if "-m venv" in ln)
    activate_at = next(i for i, ln in enumerate(ci_lines) if "/bin/activate" in ln)
    assert venv_at < activate_at < ci_lines.index(test_cmd)


def test_every_third_party_import_of_the_tests_is_in_the_test_extra() -> None:
    """A test that imports a package the `[test]` extra lacks fails for a new user
    before any test runs (quadprog did); check the declared names directly."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!~ ;\[]", d, 1)[0].lower() for d in project["dependencies"]}
    declared |= {re.split(r"[<>=!~ ;\[]", d, 1)[0].lower() for d in project["optional-dependencies"]["test"]}
    # import name -> distribution name, for the packages whose names differ
    dist_of = {"serial": "pyserial", "yaml": "pyyaml", "cryptography": "cryptography"}
    local = {"pmpc", "pmpc_app", "onboard", "coordinator", "plant_sim", "hw_config", "tests"}
    imported: set[str] = set()
    for path in (ROOT / "tests").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])

    third_party = {
        name for name in imported
        if name not in local and name not in sys.stdlib_module_names and name != "__future__"
    }
    missing = sorted(n for n in third_party if dist_of.get(n, n).lower() not in declared)
    assert not missing, f"imported by tests, not declared in [test] or core: {missing}"


def test_no_merge_conflict_markers_in_the_docs() -> None:
    """A conflict left in a Markdown file breaks no code, so nothing else would notice
    (one swallowed half of the README's threat model once)."""
    for path in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            assert not line.startswith(("<<<<<<< ", ">>>>>>> ")) and line != "=======", f"{path.name}:{n}"
