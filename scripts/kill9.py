"""kill -9 at random moments of ``monostereo simulate`` and ``reconstruct``, then rerun.

Usage::

    .venv/bin/python scripts/kill9.py --trials 20 --size 128 [--work DIR] [--seed 1]

For each command: one undisturbed reference run; then, per trial, a folder holding a
complete earlier product set, a rerun killed with SIGKILL at a uniformly random moment of
the reference run's duration, and a rerun to completion. Checked after each trial:

* the products are byte-identical to the reference (every file of products.json; the
  files that carry timings are compared without them: manifest.json's render timing,
  summary.json's timings and run id; report.html without its timing rows; a LAS file
  without its header's creation day and year, which change at midnight UTC);
* nothing is left behind: no run folder, journal, lock, ``*.tmp`` file or folder.

Even trials kill anywhere in the duration of the latest run; odd ones wait until the run
holds the folder's lock (the imports are over) and kill anywhere in the rest (computing,
writing the records, the products and the switch). ``--late`` kills every trial in the
last 40 % of the run.

Prints one line per trial and a summary; exit code 1 if any trial failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent / "monostereo"


def run(args, cwd) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([str(BIN), *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return time.perf_counter() - t0


def killed(args, cwd, after_s: float, *, out: Path | None = None, rng=None) -> tuple[bool, float]:
    """Start the command, SIGKILL it after ``after_s``; (still running, seconds after start).

    With ``out`` and ``rng``: wait until the run has locked ``out`` (its lock file exists:
    the imports are over), then kill at a uniform moment of the rest of ``after_s``."""
    t0 = time.perf_counter()
    p = subprocess.Popen([str(BIN), *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        if out is not None:
            while p.poll() is None and not (out / ".monostereo.lock").exists():
                time.sleep(0.005)
            left = max(0.0, after_s - (time.perf_counter() - t0))
            after_s = rng.uniform(0.0, left)
        p.wait(timeout=after_s)
        return False, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        t = time.perf_counter() - t0
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        return True, t


def _normalised(path: Path, rel: str, out: Path) -> bytes:
    data = path.read_bytes()
    if rel.endswith((".json", ".html")):  # paths name the folder the run wrote
        data = data.replace(str(out).encode(), b"OUT")
    if rel == "manifest.json":
        d = json.loads(data)
        d.get("render", {}).pop("seconds", None)
        d.get("render", {}).pop("rays_per_second", None)
        return json.dumps(d, sort_keys=True).encode()
    if rel == "summary.json":
        d = json.loads(data)
        for k in ("timings_s", "run_id", "out_dir"):
            d.pop(k, None)
        return json.dumps(d, sort_keys=True).encode()
    if rel.endswith(".las"):  # the LAS header records the day of writing (creation day and year, bytes 90-93)
        return data[:90] + b"\0\0\0\0" + data[94:]
    if rel == "report.html":
        return re.sub(rb"time [a-z]+ \(s\)</t[dh]>\s*<td[^>]*>[^<]*", b"", data)
    return data


def products(out: Path) -> dict:
    rec = json.loads((out / "products.json").read_text())
    return {rel: _normalised(out / rel, rel, out) for rel in rec["files"]}


def leftovers(out: Path) -> list[str]:
    bad = []
    for dirpath, dirnames, filenames in os.walk(out):
        for name in dirnames + filenames:
            if name.startswith(".monostereo") or name.endswith(".tmp") or ".tmp-" in name:
                bad.append(os.path.relpath(os.path.join(dirpath, name), out))
    return bad


def trial_loop(name, args_for, ref_dir: Path, work: Path, trials: int, duration: float, rng,
               late: bool = False) -> list[dict]:
    ref = products(ref_dir)
    results = []
    for k in range(trials):
        out = work / f"{name}_{k:02d}"
        shutil.copytree(ref_dir, out, symlinks=True)  # a complete earlier product set
        # even trials: anywhere in the run; odd ones: once the run holds the folder's lock (after the
        # imports), anywhere in the rest (computing, writing the records, products and the switch)
        if late:  # --late: every trial in the last 40 % of the run (stages 6-8, the products, the switch)
            was_running, t = killed(args_for(out), work, duration * rng.uniform(0.6, 1.0))
        elif k % 2 == 0:
            was_running, t = killed(args_for(out), work, duration * rng.uniform(0.0, 1.0))
        else:
            was_running, t = killed(args_for(out), work, duration, out=out, rng=rng)
        mid = leftovers(out)
        duration = run(args_for(out), work)  # the next kill moment scales with the latest run (the load varies)
        got = products(out)
        diff = sorted(set(got) ^ set(ref)) + sorted(r for r in set(got) & set(ref) if got[r] != ref[r])
        left = leftovers(out)
        ok = not diff and not left
        results.append({"trial": k, "kill_s": t, "killed": was_running, "left_by_kill": len(mid), "diff": diff,
                        "leftovers": left, "ok": ok})
        print(f"{name} trial {k:2d}: kill {'after the lock, ' if k % 2 and not late else ''}at {t:6.2f} s ({'running' if was_running else 'already done'}), "
              f"{len(mid)} temporary entries after the kill -> rerun: "
              f"{'identical, no leftovers' if ok else f'DIFF {diff} LEFT {left}'}", flush=True)
        shutil.rmtree(out)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=1, help="seed of the kill moments")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--only", choices=("simulate", "reconstruct"), default=None)
    ap.add_argument("--late", action="store_true", help="kill every trial in the last 40 %% of the run")
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="kill9-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(a.seed)
    sim_args = lambda out: ["simulate", "--default", "--size", str(a.size), "--seed", "3", "--quiet",  # noqa: E731
                            "--out", str(out)]
    all_results = {}
    d_sim = run(sim_args(work / "ref_sim"), work)
    run(["job-from-manifest", str(work / "ref_sim"), "--out", str(work / "job.toml")], work)
    if a.only in (None, "simulate"):
        print(f"simulate reference: {d_sim:.2f} s", flush=True)
        all_results["simulate"] = trial_loop("simulate", sim_args, work / "ref_sim", work, a.trials, d_sim, rng,
                                             a.late)
    if a.only in (None, "reconstruct"):
        rec_args = lambda out: ["reconstruct", str(work / "job.toml"), "--quiet", "--out", str(out)]  # noqa: E731
        d_rec = run(rec_args(work / "ref_rec"), work)
        print(f"reconstruct reference: {d_rec:.2f} s", flush=True)
        all_results["reconstruct"] = trial_loop("reconstruct", rec_args, work / "ref_rec", work, a.trials, d_rec,
                                                rng, a.late)
    failed = 0
    for name, res in all_results.items():
        n_ok = sum(r["ok"] for r in res)
        n_killed = sum(r["killed"] for r in res)
        failed += len(res) - n_ok
        print(f"{name}: {n_ok}/{len(res)} trials identical with no leftovers ({n_killed} killed while running)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
