"""The documentation: the README's commands are what CI runs, every Python block of the pages runs and
prints what the page says, the user docs cite nothing outside the repository, and the README, the
changelog and every page speak of nothing a user does not have.

The site build itself (``mkdocs build --strict``: links, anchors, API references) is part of the
README's test command, not of this suite.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: Pages written as documentation (the result tables under docs/paper etc. are written by commands).
PAGES = sorted(p for p in DOCS.rglob("*.md") if p.parent.name not in ("paper", "benchmark", "sweep"))

BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
#: A Python block followed by "prints" and a plain block: that block is its exact output.
BLOCK_AND_OUTPUT = re.compile(r"^```python\n(.*?)^```\n\nprints\n\n```\n(.*?)^```", re.S | re.M)


#: Runs each block (a JSON list on stdin) in a namespace of its own, in one fresh process (the imports and
#: the kernel cache are loaded once per page), and prints SEPARATOR after each block's output.
SEPARATOR = "\n=== end of block ===\n"
RUNNER = f"""
import json, sys
for code in json.load(sys.stdin):
    exec(compile(code, "<docs block>", "exec"), {{"__name__": "__main__"}})
    print({SEPARATOR!r}, end="", flush=True)
"""


def _run(*blocks: str) -> list[str]:
    """The output of each block, run in order in one fresh process."""
    result = subprocess.run([sys.executable, "-c", RUNNER], input=json.dumps(blocks), capture_output=True,
                            text=True, cwd=ROOT, timeout=900)
    assert result.returncode == 0, result.stderr[-4000:]
    outputs = result.stdout.split(SEPARATOR)
    assert len(outputs) == len(blocks) + 1 and outputs[-1] == ""
    return outputs[:-1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"^## Two commands\n\n```bash\n(.*?)^```", text, re.S | re.M)
    assert block, "README.md has no '## Two commands' bash block"
    return block.group(1).strip().splitlines()


def test_ci_runs_exactly_the_readme_test_command():
    commands = _readme_commands()
    assert len(commands) == 2
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert ci[-1] == commands[1]
    assert "pytest" in commands[1] and "mkdocs build --strict" in commands[1]
    # Both set up the same virtual environment, torch's CPU build first (a plain torch pulls CUDA).
    for command in commands:
        assert command.startswith("python3 -m venv .venv && .venv/bin/pip install -q torch==2.13.0 && ")


def test_user_docs_cite_nothing_outside_the_repository():
    sources = [ROOT / "README.md", ROOT / "train.py", *PAGES,
               *(p for folder in ("fjm_gym", "agents", "benchmarks", "examples") for p in (ROOT / folder).rglob("*.py"))]
    outside = re.compile(r"NOTES\.md|\.\./shared|\bissues? #?\d+", re.I)
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
             for p in sources for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
             if outside.search(line)]
    assert not found, "\n".join(found)


#: Wording that speaks of what a user does not have: the tracker entry a change came from, the working
#: session that made it, a bare "#12" reference, a folder outside the repository.
NOT_FOR_USERS = {
    "the issue": r"\bthe\s+issues?\b",
    "issue's": r"\bissue's|\bissues'",
    "this session": r"\bthis\s+session\b",
    "a bare #NN": r"(?<![\w&/#])#\d+\b",
    "../shared": r"\.\./shared",
}
#: Everything a user reads as prose: the README, the changelog and every page under docs/ (the result
#: tables written by commands included).
USER_TEXTS = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted(DOCS.rglob("*.md"))]


def _not_for_users(text: str) -> list[tuple[int, str]]:
    """(line, what) of each match of :data:`NOT_FOR_USERS` in ``text`` (a match may span lines)."""
    found = []
    for what, pattern in NOT_FOR_USERS.items():
        for match in re.finditer(pattern, text, re.I):
            found.append((text.count("\n", 0, match.start()) + 1, what))
    return sorted(found)


def test_the_wording_check_catches_what_it_is_for():
    for text, what in (("Against the issue's goals (paper scenario)", "the issue"), ("the issue's 2 N·m", "issue's"),
                       ("came out different on this\nsession's machine", "this session"),
                       ("as asked in #25.", "a bare #NN"), ("see ../shared/notes.md", "../shared")):
        assert what in {w for _, w in _not_for_users(text)}, text
    for text in ("docs/paper.md#note-12", "&#8212;", "https://github.com/numba/numba/issues/10128", "## 5 Results",
                 "an issue of scale", "the current session's logs"):
        assert not _not_for_users(text), text


def test_user_texts_speak_to_users():
    found = [f"{p.relative_to(ROOT)}:{line}: {what}" for p in USER_TEXTS
             for line, what in _not_for_users(p.read_text(encoding="utf-8"))]
    assert not found, "\n".join(found)


def test_readme_example_prints_what_it_says():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    code = BLOCK.findall(text)
    assert len(code) == 1
    claimed = re.search(r"# (e1 = .* rad)$", code[0], re.M).group(1)
    assert _run(code[0])[0].strip() == claimed


#: Pages whose Python blocks are run here (examples.md points to examples/, run by test_examples.py).
RUN_PAGES = ("index.md", "env.md", "scenarios.md", "controllers.md", "paper.md", "residual.md", "core.md")


@pytest.mark.parametrize("page", RUN_PAGES)
def test_every_python_block_of_a_page_runs(page):
    text = (DOCS / page).read_text(encoding="utf-8")
    assert BLOCK.search(text), f"{page} has no Python block: drop it from RUN_PAGES"
    expected = dict(BLOCK_AND_OUTPUT.findall(text))
    blocks = BLOCK.findall(text)
    for code, printed in zip(blocks, _run(*blocks)):
        if code in expected:
            assert printed == expected[code], f"{page}: the block's output differs from the page"
