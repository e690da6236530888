"""kill -9 during a run, then a rerun: byte-identical products, nothing left behind (issue 11).

A few fixed kill moments of ``monostereo simulate`` and one of ``reconstruct`` (real
processes, SIGKILL), using the helpers of ``scripts/kill9.py`` (which runs 20 random
moments of each: ``make kill9``). The reference is an undisturbed run of the same command
in the same session.
"""

from __future__ import annotations

import importlib.util
import random
import shutil
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location("kill9", Path(__file__).parents[1] / "scripts" / "kill9.py")
kill9 = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(kill9)


def _sim_args(out):
    return ["simulate", "--default", "--size", "64", "--seed", "3", "--quiet", "--out", str(out)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    work = tmp_path_factory.mktemp("kill9")
    seconds = kill9.run(_sim_args(work / "ref_sim"), work)
    kill9.run(["job-from-manifest", str(work / "ref_sim"), "--out", str(work / "job.toml")], work)
    return work, seconds


def _trial(work, ref_dir, args_for, after_s, name):
    out = work / name
    shutil.copytree(ref_dir, out)  # a complete earlier product set under the rerun
    kill9.killed(args_for(out), work, after_s, out=out, rng=random.Random(0))  # after the imports
    kill9.run(args_for(out), work)
    assert kill9.products(out) == kill9.products(ref_dir)
    assert kill9.leftovers(out) == []


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.4, 0.85, 0.97])
def test_simulate_killed_then_rerun_gives_the_same_products(reference, fraction):
    work, seconds = reference
    _trial(work, work / "ref_sim", _sim_args, fraction * seconds, f"sim_{fraction}")


@pytest.mark.slow
def test_a_killed_first_run_leaves_nothing_and_a_rerun_completes(reference):
    work, seconds = reference
    out = work / "fresh"
    kill9.killed(_sim_args(out), work, 0.9 * seconds)
    assert kill9.leftovers(out) == [] or not any(p.name == "products.json" for p in out.iterdir())
    kill9.run(_sim_args(out), work)
    assert kill9.products(out) == kill9.products(work / "ref_sim") and kill9.leftovers(out) == []


@pytest.mark.slow
def test_reconstruct_killed_late_then_rerun_gives_the_same_products(reference):
    work, _ = reference

    def rec_args(out):
        return ["reconstruct", str(work / "job.toml"), "--quiet", "--out", str(out)]

    seconds = kill9.run(rec_args(work / "ref_rec"), work)
    _trial(work, work / "ref_rec", rec_args, 0.9 * seconds, "rec_kill")
