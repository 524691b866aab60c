"""The product's text holds no development history, and the README stays short.

The README, the docs, the models' notes, the recipes, and the code's docstrings, comments and help
texts describe the project as it is. They name no working sessions, commit hashes or clock-time
ranges of runs, no paths under /tmp, and no file outside the repository. The record of what was
measured and decided lives in dated entries under docs/experiments/, written about the project.
"""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 300

# What the product files are: the user-facing text and the shipped code.
PRODUCT_GLOBS = ("README.md", "docs/**/*.md", "docs/**/*.json", "docs/**/*.yaml", "models/README.md", "models/*.yaml",
                 "recipes/*.yaml", "torchrl_pp/**/*.py", "torchrl_pp/**/*.yaml", "envs/**/*.py", "bench/*.py",
                 "scripts/**/*")

# What may not appear in them.
HISTORY = {
    "a working session": re.compile(r"\bsession\s+[0-9]+", re.IGNORECASE),
    "a path under /tmp": re.compile(r"/tmp/"),
    "a machine's home folder": re.compile(r"(?<![\w.])(?:/root|/home/[\w.-]+|/Users/[\w.-]+)/"),
    "a file outside the repository": re.compile(r"REFERENCE(?:\.md|\s+§)|docs/NOTES\.md"),
    "a commit hash": re.compile(r"\bcommits?\b\W{0,3}(?:at\s+|of\s+)?`?[0-9a-f]{7,40}\b", re.IGNORECASE),
    "a clock-time range": re.compile(r"\b[0-2]?[0-9]:[0-5][0-9]\s*[–—-]\s*[0-2]?[0-9]:[0-5][0-9]\b"),
}


def _candidates() -> list[str]:
    """The repository's files that git tracks or would track (new, not ignored); a plain walk without git."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, text=True, timeout=60, check=True).stdout
        return sorted({line for line in out.splitlines() if line})
    except (OSError, subprocess.SubprocessError):
        return sorted(str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file() and ".git" not in p.parts)


def _is_product(rel: str) -> bool:
    """Whether a repository path matches :data:`PRODUCT_GLOBS` (``**``: any depth, ``*``: one name)."""
    for glob in PRODUCT_GLOBS:
        pattern = re.escape(glob).replace(r"\*\*/", "(?:[^/]+/)*").replace(r"\*", "[^/]*")
        if re.fullmatch(pattern, rel):
            return True
    return False


def product_files() -> list[str]:
    return [rel for rel in _candidates() if _is_product(rel) and (ROOT / rel).is_file()]


def offending_lines(rel: str) -> list[str]:
    """``file:line: what: text`` for every line of the file that holds development history."""
    try:
        text = (ROOT / rel).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return []
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for what, pattern in HISTORY.items():
            if pattern.search(line):
                found.append(f"{rel}:{number}: {what}: {line.strip()[:160]}")
    return found


PRODUCT_FILES = product_files()


def test_the_product_files_are_found():
    assert "README.md" in PRODUCT_FILES and "models/README.md" in PRODUCT_FILES
    assert any(f.startswith("docs/experiments/") for f in PRODUCT_FILES)
    assert any(f.startswith("torchrl_pp/eval/") for f in PRODUCT_FILES)
    assert not any(f.startswith("tests/") for f in PRODUCT_FILES)


@pytest.mark.parametrize("rel", PRODUCT_FILES)
def test_no_development_history_in_product_text(rel):
    found = offending_lines(rel)
    assert not found, "development history in the product's text (dated entries go under docs/experiments/):\n" \
        + "\n".join(found)


@pytest.mark.parametrize("line, caught", [
    ("measured in session 24 on the suite", True),
    ("(Session 4) compares it", True),
    ("side scripts in /tmp/s25", True),
    ("REFERENCE.md §3", True),
    ("layer sizes (REFERENCE §1)", True),
    ("measured in ``docs/NOTES.md``", True),
    ("commit d30b65a's code", True),
    ("at commit 6a177d5, with bitwise-equal weights", True),
    ("45:19, 2026-12-17 07:52–08:38, beside a run", True),
    ("2026-12-14 05:09-05:29", True),
    ("the commit message says what changed", False),
    ("a wall time of 38:46 on 2 cores", False),
    ("python -m pytest -q -p no:xdist tests", False),
    ("sessions of the cell: every scene reseeds", False),
])
def test_the_patterns_catch_history_and_pass_plain_text(line, caught):
    assert any(p.search(line) for p in HISTORY.values()) is caught


MARKDOWN_LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")


@pytest.mark.parametrize("rel", [f for f in PRODUCT_FILES if f.endswith(".md")])
def test_markdown_links_point_into_the_repository(rel):
    """Every relative link of a Markdown file names a file or folder that exists."""
    text = (ROOT / rel).read_text(encoding="utf-8")
    broken = [f"{rel}:{text[:m.start()].count(chr(10)) + 1}: {m.group(1)}" for m in MARKDOWN_LINK.finditer(text)
              if not re.match(r"[a-z]+:", m.group(1)) and not ((ROOT / rel).parent / m.group(1)).exists()]
    assert not broken, "links to files that are not in the repository:\n" + "\n".join(broken)


def test_readme_is_at_most_300_lines():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail into docs/"
