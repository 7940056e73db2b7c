"""The documents stay true to the repository: links, file paths, commands, tables, wording, picture.

Fast (no process is spawned, nothing is measured): every relative link and
every repository path a document names exists; every ``pmpc`` command in a
code block parses with the current CLI, and the usage table's options exist
(the demo's row names every option it has); every generated table equals its
generator's output (``scripts/docs_tables.py --check``); no document,
docstring or comment speaks of how the project was developed; the README's
picture is the output of ``scripts/readme_figure.py``.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import io
import re
import shlex
import struct
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Documents a link may name before they are in the repository (none).
PENDING: set[str] = set()

TOP = ("onboard", "coordinator", "plant_sim", "hw_config", "pmpc", "pmpc_app", "tests", "docs", "deploy",
       "scripts", ".ci")


def _documents(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def _load_script(name: str, root: Path = ROOT):
    import sys

    spec = importlib.util.spec_from_file_location(f"_docs_{name}", root / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _tree(root: Path, files: dict[str, str]) -> Path:
    """A scratch repository: each path (relative to ``root``) written with its text."""
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


# --------------------------------------------------------------------------- links and paths

_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_PATH = re.compile(r"(?<![\w./-])((?:%s)/[\w./*{},<>@-]*[\w/*}>]|README\.md|CHANGELOG\.md|pyproject\.toml)"
                   % "|".join(re.escape(t) for t in TOP))
_TEST_NODE = re.compile(r"`(?:tests/)?(test_\w+\.py)::(test_\w+)`")


def missing_targets(root: Path = ROOT) -> list[str]:
    """``doc:line: target`` for every relative link or named repository path that does not exist."""
    out = []
    for doc in _documents(root):
        rel_doc = doc.relative_to(root)
        for n, line in enumerate(doc.read_text().splitlines(), 1):
            for target in _LINK.findall(line):
                if re.match(r"[a-z]+:", target) or target.startswith("#"):
                    continue  # a URL or an anchor in the same page
                path = (doc.parent / target.split("#", 1)[0]).resolve()
                rel = path.relative_to(root.resolve()) if root.resolve() in path.parents else path
                if not path.exists() and str(rel) not in PENDING:
                    out.append(f"{rel_doc}:{n}: link {target}")
            for name in _PATH.findall(_LINK.sub("", line)):  # a link's target is checked above
                name = name.rstrip("/.")
                if any(c in name for c in "*{<"):
                    continue
                if not (root / name).exists() and name not in PENDING:
                    out.append(f"{rel_doc}:{n}: path {name}")
            for file, test in _TEST_NODE.findall(line):
                src = root / "tests" / file
                if not src.exists() or f"def {test}(" not in src.read_text():
                    out.append(f"{rel_doc}:{n}: test {file}::{test}")
    return out


def test_every_link_and_named_path_exists() -> None:
    assert missing_targets() == []


def test_a_broken_link_or_path_is_found(tmp_path: Path) -> None:
    _tree(tmp_path, {"onboard/fusion.py": "",
                     "README.md": "[ok](onboard/fusion.py) [gone](docs/nothing.md) `onboard/nothing.py`\n",
                     "docs/a.md": "[up](../README.md) `onboard/fusion.py` `test_x.py::test_y`\n"})
    assert missing_targets(tmp_path) == ["README.md:1: link docs/nothing.md", "README.md:1: path onboard/nothing.py",
                                         "docs/a.md:1: test test_x.py::test_y"]


# --------------------------------------------------------------------------- commands

def _code_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block."""
    return re.findall(r"^```([^\n]*)\n(.*?)^```", text, re.S | re.M)


def shown_commands(text: str) -> list[list[str]]:
    """The argv (after ``pmpc``) of every ``pmpc`` / ``python3 -m pmpc`` command in the code blocks.

    Commands are the lines of ``sh`` blocks and the ``$ `` lines of any block (a
    terminal transcript); the rest of a plain block is output or a sketch.
    """
    cmds = []
    for lang, block in _code_blocks(text):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip()
            if line.startswith("$ "):
                line = line[2:]
            elif lang.strip() not in ("sh", "bash", "console", "shell"):
                continue
            for part in re.split(r"&&|;|\|\|?", line.split("  #", 1)[0]):
                try:
                    words = shlex.split(part)
                except ValueError:
                    continue
                while words and words[0] in ("sudo",):
                    words = words[1:]
                if words[:1] == ["pmpc"]:
                    cmds.append(words[1:])
                elif words[:3] in (["python3", "-m", "pmpc"], ["python", "-m", "pmpc"]):
                    cmds.append(words[3:])
    return cmds


def inline_commands(text: str) -> list[list[str]]:
    """The words of every inline ``pmpc ...`` code span (a command, or a command named with some options)."""
    spans = re.findall(r"`(?:python3 -m )?pmpc ([^`]+)`", text)
    return [s.split() for s in spans if re.match(r"[a-z]", s) and "->" not in s and "," not in s]


def _unknown_options(words: list[str]) -> str | None:
    """None if ``words`` start with a sub-command and every ``--option`` among them is one of its options."""
    parser, path = _parser(), []
    for word in words:
        subs = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
        if not subs or word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
        path.append(word)
    if not path:
        return f"no command {words[0]!r}"
    known = {s for a in parser._actions for s in a.option_strings}
    unknown = [w for w in words if w.startswith("--") and w.split("=")[0] not in known]
    return f"pmpc {' '.join(path)} has no {unknown}" if unknown else None


@functools.lru_cache(maxsize=1)
def _parser():
    from pmpc_app.cli import build_parser

    return build_parser()


def _parse(argv: list[str]) -> str | None:
    """None if the CLI accepts ``argv``, else what argparse said."""
    from contextlib import redirect_stderr

    err = io.StringIO()
    try:
        with redirect_stderr(err):
            _parser().parse_args(argv)
    except SystemExit as exc:
        return f"exit {exc.code}: {err.getvalue().strip().splitlines()[-1:]}"
    return None


def test_every_command_in_a_code_block_parses() -> None:
    """Code blocks parse whole; an inline ``pmpc x --opt`` names a real command and real options."""
    bad = []
    count = 0
    for doc in _documents():
        for argv in shown_commands(doc.read_text()):
            count += 1
            why = _parse(argv)
            if why:
                bad.append(f"{doc.name}: pmpc {shlex.join(argv)}: {why}")
        for words in inline_commands(doc.read_text()):
            count += 1
            why = _unknown_options(words)
            if why:
                bad.append(f"{doc.name}: `pmpc {' '.join(words)}`: {why}")
    assert count >= 20 and bad == []


def test_a_command_the_cli_refuses_is_found() -> None:
    text = "```sh\npmpc demo --quiet && python3 -m pmpc demo --no-such-option  # comment\n```\n"
    cmds = shown_commands(text)
    assert cmds == [["demo", "--quiet"], ["demo", "--no-such-option"]]
    assert _parse(cmds[0]) is None and _parse(cmds[1]) is not None
    assert inline_commands("run `pmpc onboard --state-dir` or `pmpc demo --no-such`") == [
        ["onboard", "--state-dir"], ["demo", "--no-such"]]
    assert _unknown_options(["onboard", "--state-dir"]) is None
    assert "--no-such" in _unknown_options(["demo", "--no-such"])
    assert _unknown_options(["launch", "--x"]) == "no command 'launch'"


def _usage_rows() -> dict[str, list[str]]:
    """Command path (``coordinator serve``) -> the synopses of its rows in README's usage table."""
    section = README.read_text().split("## Usage", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, list[str]] = {}
    for line in section.splitlines():
        if not line.startswith("| `pmpc "):
            continue
        cell = line.split(" | ")[0].lstrip("| ")
        for synopsis in re.findall(r"`(pmpc [^`]+)`", cell):
            words = synopsis.split()
            path = " ".join(w for w in words[1:3] if re.fullmatch(r"[a-z]+", w))
            rows.setdefault(path, []).append(synopsis)
    return rows


def _options(path: str) -> set[str]:
    from pmpc_app.cli import build_parser

    parser = build_parser()
    for word in path.split():
        sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        parser = sub.choices[word]
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--") and s != "--help"}


def test_the_usage_table_names_real_options_and_every_option() -> None:
    rows = _usage_rows()
    assert {"demo", "report", "replicate", "bench", "provision", "coordinator serve", "onboard", "sim", "doctor",
            "keys show", "keys check", "config check", "config show"} <= set(rows)
    for path, synopses in rows.items():
        named = {o for s in synopses for o in re.findall(r"--[a-z][a-z0-9-]*", s)}
        assert named <= _options(path), f"{path}: {sorted(named - _options(path))}"
    for path, synopses in rows.items():  # complete synopses: what --help lists, the table shows
        named = {o for s in synopses for o in re.findall(r"--[a-z][a-z0-9-]*", s)}
        assert _options(path) - named == set(), f"{path}'s synopsis leaves out options --help lists"


# --------------------------------------------------------------------------- generated tables

def test_generated_tables_are_their_generators_output() -> None:
    tables = _load_script("docs_tables")
    assert tables.check() == []
    marked = {m for doc in _documents() for m in re.findall(r"<!-- table: (\S+) ", doc.read_text())}
    assert marked == {t.name for t in tables.TABLES}, "every registered table appears in a document"


def test_a_table_edited_by_hand_is_found(tmp_path: Path) -> None:
    tables = _load_script("docs_tables")
    (tmp_path / "docs" / "data").mkdir(parents=True)
    (tmp_path / "scripts").mkdir()
    for t in tables.TABLES:
        for rel in (t.generator.split()[0], *t.data):
            (tmp_path / rel).write_bytes((ROOT / rel).read_bytes())
    perf = (ROOT / "docs" / "performance.md").read_text()
    (tmp_path / "README.md").write_text("")
    (tmp_path / "docs" / "performance.md").write_text(perf)
    assert tables.check(tmp_path) == []
    (tmp_path / "docs" / "performance.md").write_text(perf.replace("| 4 |", "| 5 |", 1))
    assert tables.check(tmp_path) and "differs" in tables.check(tmp_path)[0]


# --------------------------------------------------------------------------- process words

PROCESS_WORDS = re.compile("|".join([
    r"\b(?:this|last|first|second|third|fourth|fifth|earlier|previous|next|one|an? earlier|a later) session\b",
    r"\bsessions? (?:ago|before|earlier)\b",
    r"\bissues? #?\d+",
    r"\b(?:the|a|this|our|one) reviews?\b(?! of)",
    r"\breviewers?\b",
    r"\breview (?:found|measured|rebuilt|said|asked|mends?)\b",
    r"\bhelpers? (?:found|measured|wrote|built|did|reported|said)\b",
    r"\b(?:before|after) the fix\b",
]), re.I)

#: Must match: the development sense.
POSITIVE = ["The table is from the first session", "this session's final code", "measured earlier this session",
            "rows named last session", "(issue 16 ...)", "The targets (issue 14)", "see issue #12",
            "(a review measured -1.79)", "Correct three claims a review found wrong", "a reviewer asked",
            "the helper measured 3 ms", "helpers found it", "two sessions ago", "before the fix it was 2x"]
#: Must not: the protocol and code senses of the same words.
NEGATIVE = ["a rosserial session", "the TLS session resumes", "HostSession state machine", "an XRCE session",
            "pmpc/wire/rosserial_session.py", "one helper opens the pty", "a helper function in conftest",
            "the client issues a request", "issues raised by the loader", "review the output of pmpc doctor",
            "a session per connection"]


def _python_prose(path: Path) -> list[tuple[int, str]]:
    """(line, text) of every comment and docstring of a Python file."""
    src = path.read_text()
    found = [(tok.start[0], tok.string) for tok in tokenize.generate_tokens(io.StringIO(src).readline)
             if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                found.append((node.body[0].lineno, doc))
    return found


def process_words(root: Path = ROOT) -> list[str]:
    """``file:line: match`` for every development-process phrase in documents, docstrings and comments."""
    out = []
    texts = _all_prose(root)
    for rel, n, text in texts:
        for m in PROCESS_WORDS.finditer(text):
            out.append(f"{rel}:{n}: {m.group(0)!r}")
    return out


def test_the_pattern_tells_the_development_sense_from_the_protocol_sense() -> None:
    assert [s for s in POSITIVE if not PROCESS_WORDS.search(s)] == []
    assert [s for s in NEGATIVE if PROCESS_WORDS.search(s)] == []


def test_no_document_docstring_or_comment_speaks_of_the_development() -> None:
    assert process_words() == []


def test_a_process_word_that_comes_back_is_found(tmp_path: Path) -> None:
    _tree(tmp_path, {"README.md": "A guide.\n", "docs/x.md": "Fine.\nMeasured in the last session.\n",
                     "onboard/m.py": '"""Issue 16: keys."""\n\nX = "issue 16 in a string is data"  # a review found it\n'})
    assert process_words(tmp_path) == ["docs/x.md:2: 'last session'", "onboard/m.py:3: 'a review'",
                                       "onboard/m.py:1: 'Issue 16'"]


# --------------------------------------------------------------------------- design citations

_CITE = re.compile(r"docs/design\.md,\s+([^);,\n]+)")


@functools.lru_cache(maxsize=4)
def _all_prose(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """(file, line, text) of every document line and every comment and docstring of the code (read once)."""
    texts = []
    for doc in _documents(root):
        texts += [(str(doc.relative_to(root)), n, ln) for n, ln in enumerate(doc.read_text().splitlines(), 1)]
    for folder in TOP:
        for path in sorted((root / folder).rglob("*")) if (root / folder).is_dir() else []:
            if "__pycache__" in path.parts or not path.is_file():
                continue
            rel = str(path.relative_to(root))
            if path.suffix == ".py":
                texts += [(rel, n, t) for n, t in _python_prose(path)]
            elif path.suffix in (".yaml", ".yml", ".service", ".example") or path.name in ("armv7-check", "run"):
                texts += [(rel, n, ln) for n, ln in enumerate(path.read_text().splitlines(), 1) if "#" in ln]
    return texts


def bad_design_citations(root: Path = ROOT) -> list[str]:
    """Citations of a design document that is not in the repository, or of a section docs/design.md lacks."""
    design = (root / "docs" / "design.md").read_text()
    sections = [h.strip().lower() for h in re.findall(r"^#{2,3} (.+)$", design, re.M)]
    levers = {int(n) for n in re.findall(r"^(\d+)\. \*\*", design, re.M)}
    out = []
    for rel, n, text in _all_prose(root):
        flat = " ".join(text.split())
        if re.search(r"(?<![\w/])DESIGN(?:\.md)?\b", flat):
            out.append(f"{rel}:{n}: cites DESIGN.md")
        for cite in _CITE.findall(flat):
            cite = cite.strip().lower()
            if re.match(r"levers? \d", cite):
                nums = [int(x) for x in re.findall(r"\d+", cite)]
                if not set(nums) <= levers:
                    out.append(f"{rel}:{n}: no lever {nums} in docs/design.md")
            elif not any(cite.startswith(s) for s in sections):
                out.append(f"{rel}:{n}: no section {cite[:30]!r} in docs/design.md")
    return out


def test_design_citations_name_a_section_of_docs_design() -> None:
    assert bad_design_citations() == []


def test_a_citation_of_a_missing_section_is_found(tmp_path: Path) -> None:
    _tree(tmp_path, {"README.md": "", "docs/design.md": "# D\n\n## Method\n\n## Levers\n\n1. **One**\n2. **Two**\n",
                     "pmpc/m.py": '"""See docs/design.md, lever 2, docs/design.md, method, and DESIGN.md lever 13."""\n'
                                  "# docs/design.md, lever 7; docs/design.md, the cloud tier\n"})
    assert bad_design_citations(tmp_path) == ["pmpc/m.py:2: no lever [7] in docs/design.md",
                                              "pmpc/m.py:2: no section 'the cloud tier' in docs/design.md",
                                              "pmpc/m.py:1: cites DESIGN.md"]


# --------------------------------------------------------------------------- README and its picture

def _png_text(path: Path) -> dict[str, str]:
    data, i, out = path.read_bytes(), 8, {}
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    while i < len(data):
        (n,), kind = struct.unpack(">I", data[i:i + 4]), data[i + 4:i + 8]
        if kind == b"tEXt":
            key, _, value = data[i + 8:i + 8 + n].partition(b"\0")
            out[key.decode("latin-1")] = value.decode("latin-1")
        i += 12 + n
    return out


def test_the_readme_picture_is_the_figure_scripts_output() -> None:
    fig = _load_script("readme_figure")
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README.read_text())
    assert images == [str(fig.OUT.relative_to(ROOT))]
    stamp = _png_text(fig.OUT)
    assert stamp.get("Source") == fig.SOURCE == "scripts/readme_figure.py"
    assert stamp.get("Command") == "pmpc " + " ".join(fig.DEMO)
    assert fig.OUT.stat().st_size < 300_000, "keep the picture small"


def test_the_readme_is_a_short_guide() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= 300
    for doc in ("design", "performance", "control", "threat-model", "reliability", "deploy"):
        assert f"(docs/{doc}.md)" in README.read_text()


@pytest.mark.parametrize("doc", ["design", "performance", "control", "threat-model", "reliability", "deploy",
                                 "protocol", "packed-format", "overlap"])
def test_each_document_exists_with_a_title(doc: str) -> None:
    assert (ROOT / "docs" / f"{doc}.md").read_text().startswith("# ")


def test_the_changelog_and_the_package_version_move_together() -> None:
    import tomllib

    from pmpc import __version__

    text = (ROOT / "CHANGELOG.md").read_text()
    versions = re.findall(r"^## \[(\d+\.\d+\.\d+)\] - \d{4}-\d{2}-\d{2}$", text, re.M)
    assert text.index("## [Unreleased]") < text.index(f"## [{versions[0]}]")
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert versions[0] == pyproject == __version__
