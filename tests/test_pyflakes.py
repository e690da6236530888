"""The library source is free of what pyflakes finds: unused imports and locals, undefined names,
redefinitions (reference: pyflakes, an independent static checker). The check must also fail on
a file with such a mistake, so it cannot pass vacuously."""

from __future__ import annotations

from pathlib import Path

from pyflakes.api import checkPath, checkRecursive
from pyflakes.reporter import Reporter

SRC = Path(__file__).resolve().parents[1] / "src" / "monostereo"


class _Collect:
    def __init__(self):
        self.lines: list[str] = []

    def write(self, text: str) -> None:
        self.lines.append(text)

    def flush(self) -> None:
        pass


def _check(paths: list[str], recursive: bool = True) -> list[str]:
    out = _Collect()
    reporter = Reporter(out, out)
    n = checkRecursive(paths, reporter) if recursive else sum(checkPath(p, reporter) for p in paths)
    return [line for line in "".join(out.lines).splitlines() if line.strip()] if n else []


def test_pyflakes_finds_nothing_in_src():
    problems = _check([str(SRC)])
    assert not problems, "pyflakes:\n" + "\n".join(problems)


def test_pyflakes_catches_an_unused_local(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\ndef f():\n    unused = 1\n    return undefined_name\n")
    problems = _check([str(bad)], recursive=False)
    assert len(problems) == 3 and any("undefined_name" in p for p in problems)
