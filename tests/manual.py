"""Run the fenced blocks of a Markdown chapter of the manual, as a reader would.

Rules (the manual's contract, stated in docs/index.md):

- ```console  — every line that starts with ``$ `` is run by bash in the chapter's folder and
  must exit 0 (a command ending in ``# exit 2`` must exit 2 with one ``error:`` line on
  stderr: a user's mistake); other lines are example output.
- ```python   — run in order in one namespace per chapter.
- any block with ``title="path"`` in its info string — written to that file first.
- any other block, and a block right after ``<!-- not run: reason -->``, is shown, not run.

The chapter's folder is a fresh temporary directory holding symlinks ``examples/`` and
``data/`` to the repository's, and ``.venv/bin`` leads PATH.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^(?P<indent> {0,3})(?P<fence>```+)(?P<info>[^`]*)$")
NOT_RUN = re.compile(r"<!--\s*not run:\s*(?P<why>.+?)\s*-->")


@dataclass(frozen=True)
class Block:
    """A fenced block: its language, title (a file to write), text and first line number."""

    language: str
    title: str | None
    text: str
    line: int
    run: bool


def blocks(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown file, in order."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        info = m["info"].strip()
        language = info.split()[0] if info else ""
        t = re.search(r'title="([^"]+)"', info)
        previous = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
        run = NOT_RUN.search(previous) is None
        start, body = i + 1, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(m["fence"]):
            body.append(lines[i][len(m["indent"]):] if lines[i].startswith(m["indent"]) else lines[i])
            i += 1
        out.append(Block(language, t.group(1) if t else None, "\n".join(body) + "\n", start, run))
        i += 1
    return out


def chapter_folder(tmp: Path) -> Path:
    """A fresh folder with ``examples``, ``data`` and ``.venv`` linked to the repository's."""
    for name in ("examples", "data"):
        if (REPO / name).exists():
            (tmp / name).symlink_to(REPO / name, target_is_directory=True)
    (tmp / ".venv").symlink_to(Path(sys.prefix),
                               target_is_directory=True)
    return tmp


#: Each ``$`` line runs in a new bash that first restores the exported variables and the
#: folder the previous one left (so ``source .venv/bin/activate`` and ``cd`` carry over).
SHELL_WRAPPER = (
    'source "$1/.manual-env" 2>/dev/null; cd "$(cat "$1/.manual-cwd" 2>/dev/null || echo "$1")"; '
    'eval "$2"; rc=$?; export -p > "$1/.manual-env"; pwd > "$1/.manual-cwd"; exit $rc'
)


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["COLUMNS"] = "100"
    env.pop("FORCE_COLOR", None)
    return env


def commands(block: Block) -> list[tuple[int, str]]:
    """The ``$`` commands of a console block (a line ending in ``\\`` continues on the next)."""
    out: list[tuple[int, str]] = []
    lines = block.text.splitlines()
    k = 0
    while k < len(lines):
        if lines[k].startswith("$ "):
            start, command = k, lines[k][2:]
            while command.endswith("\\") and k + 1 < len(lines):
                k += 1
                command = command[:-1] + " " + lines[k].strip()
            out.append((start, command))
        k += 1
    return out


def run_console(block: Block, cwd: Path, source: str) -> None:
    for k, command in commands(block):
        expect = 2 if re.search(r"#\s*exit 2\s*$", command) else 0
        r = subprocess.run(["bash", "-c", SHELL_WRAPPER, "manual", str(cwd), command], cwd=cwd, env=environment(),
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == expect, (
            f"{source}:{block.line + k}: `{command}` exited {r.returncode} (expected {expect})\n"
            f"stdout:\n{r.stdout[-3000:]}\nstderr:\n{r.stderr[-3000:]}"
        )
        if expect == 2:  # a user's mistake: one line on stderr, no traceback
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith("error: "), f"{source}:{block.line + k}: {r.stderr!r}"


def run_python(block: Block, cwd: Path, namespace: dict, source: str) -> None:
    old = Path.cwd()
    os.chdir(cwd)
    try:
        code = compile(block.text, f"{source}:{block.line}", "exec")
        exec(code, namespace)  # noqa: S102 - the manual's own examples
    finally:
        os.chdir(old)


def run_chapter(path: Path, tmp: Path) -> int:
    """Run every block of ``path``; the number of blocks that ran."""
    cwd = chapter_folder(tmp)
    namespace: dict = {"__name__": "__manual__"}
    source = str(path.relative_to(REPO))
    ran = 0
    for block in blocks(path):
        if not block.run:
            continue
        if block.title:
            target = cwd / block.title
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(block.text, encoding="utf-8")
            ran += 1
        elif block.language == "console":
            run_console(block, cwd, source)
            ran += 1
        elif block.language == "python":
            run_python(block, cwd, namespace, source)
            ran += 1
    return ran
