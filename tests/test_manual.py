"""The manual is executed: every runnable block of README.md and docs/*.md (rules in tests/manual.py).

Reference: the manual's own text; a block that does not run as written fails here.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import pytest

from manual import REPO, blocks, run_chapter

CHAPTERS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
matplotlib.use("Agg")


@pytest.mark.slow
@pytest.mark.parametrize("chapter", CHAPTERS, ids=lambda p: str(p.relative_to(REPO)))
def test_chapter_runs_as_written(chapter: Path, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    run_chapter(chapter, tmp_path)


def test_every_chapter_is_in_the_site_nav():
    """mkdocs.yml lists every chapter of docs/ (a chapter nobody can reach is not a manual)."""
    nav = (REPO / "mkdocs.yml").read_text(encoding="utf-8")
    missing = [p.name for p in sorted((REPO / "docs").glob("*.md")) if p.name not in nav]
    assert not missing, f"add to mkdocs.yml nav: {missing}"


def test_the_runner_reads_blocks_titles_and_skips(tmp_path):
    md = tmp_path / "x.md"
    md.write_text('a\n```toml title="j.toml"\nk = 1\n```\n<!-- not run: needs a cluster -->\n'
                  '```console\n$ false\n```\n```python\nx = 1\n```\n', encoding="utf-8")
    got = blocks(md)
    assert [(b.language, b.title, b.run) for b in got] == [("toml", "j.toml", True), ("console", None, False),
                                                           ("python", None, True)]
    assert got[0].text == "k = 1\n"


@pytest.mark.slow
def test_the_site_builds(tmp_path):
    """`make docs`: MkDocs builds the manual in strict mode (a broken link or nav entry fails)."""
    import subprocess
    import sys

    mkdocs = Path(sys.executable).with_name("mkdocs")
    r = subprocess.run([str(mkdocs), "build", "--strict", "--quiet", "-d", str(tmp_path / "site")], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "index.html").is_file()
