"""Two source trees by turns on one scene, with one forced dense tile plan: the dense stage's
time of each and whether their products are the same bytes.

For a change of the dense stage that must not move the products (e.g. the per-tile
rectification of ``match.rectify.rectified_window``): the default scene is simulated once, then
``monostereo.pipeline.reconstruct.reconstruct`` runs in fresh processes, alternately with
``PYTHONPATH`` set to ``--base SRC`` (the other tree's ``src``) and to this tree's ``src``,
``--turns`` times each, with the tile core forced to ``--tile-px`` in both (the trees' memory
models may plan differently for one budget). Printed per run: the load average before it, the
dense stage's seconds, the tile count and the SHA-256 of ``dem.tif`` and ``cloud.las``; then the
mean dense time of each tree (the first run of each is dropped: numba compiles there when the
kernels changed) and their ratio (the peer: the base tree, by turns on the same machine).

Run: ``.venv/bin/python benchmarks/dense_turns.py --base /tmp/base/src [--size 2048]
[--tile-px 712] [--turns 3] [--keep DIR]`` (the base e.g. ``git archive REV src | tar -x -C /tmp/base``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"

_CHILD = """
import hashlib, json, sys
from pathlib import Path
import monostereo.pipeline.reconstruct as R
from monostereo.io.reconstruct_job import load_reconstruct_job
tile = int(sys.argv[3])
R._dense_tile_plan = lambda *a, **k: tile  # the same plan in both trees
out = Path(sys.argv[2])
res = R.reconstruct(load_reconstruct_job(Path(sys.argv[1])), out)
sha = {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in ("dem.tif", "cloud.las")}
print(json.dumps({"dense_s": res.summary["timings_s"]["dense"], "tiles": res.summary["dense_tiles"]["count"],
                  "sha": sha, "src": R.__file__}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="the other tree's src folder (the peer)")
    ap.add_argument("--size", type=int, default=2048, help="frame size (px, default 2048)")
    ap.add_argument("--tile-px", type=int, default=712, help="the forced tile core (px, default 712)")
    ap.add_argument("--turns", type=int, default=3, help="runs of each tree (default 3)")
    ap.add_argument("--keep", type=Path, default=None, help="simulate into / reuse this folder")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="monostereo-turns-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        job = root / "job.toml"
        if not job.is_file():
            sys.path.insert(0, str(SRC))
            from monostereo.pipeline.demo import write_job_from_manifest
            from monostereo.pipeline.simulate import simulate_default

            write_job_from_manifest(simulate_default(root / "sim", size=args.size, seed=3), job)
        runs = {"base": [], "this": []}
        for _ in range(args.turns):
            for name, src in (("base", args.base.resolve()), ("this", SRC)):
                load = os.getloadavg()[0]
                env = {**os.environ, "PYTHONPATH": str(src)}
                out = subprocess.run([sys.executable, "-c", _CHILD, str(job), str(root / "recon"), str(args.tile_px)],
                                     capture_output=True, text=True, env=env, check=False)
                if out.returncode != 0:
                    raise SystemExit(f"{name}: the run failed:\n{out.stderr[-2000:]}")
                r = json.loads(out.stdout.strip().splitlines()[-1])
                shutil.rmtree(root / "recon", ignore_errors=True)
                runs[name].append(r)
                print(f"{name:4s} load {load:4.1f}  dense {r['dense_s']:7.2f} s  {r['tiles']} tiles  dem "
                      f"{r['sha']['dem.tif'][:16]}  las {r['sha']['cloud.las'][:16]}  ({r['src']})", flush=True)
        same = all(r["sha"] == runs["base"][0]["sha"] for rs in runs.values() for r in rs)
        mean = {k: sum(r["dense_s"] for r in v[1:]) / max(len(v) - 1, 1) for k, v in runs.items()}
        print(f"dense stage, mean of runs 2..{args.turns}: base {mean['base']:.2f} s, this {mean['this']:.2f} s, "
              f"ratio {mean['this'] / mean['base']:.2f}; DEM and LAS identical in every run: {same}; "
              f"load average {os.getloadavg()[0]:.2f}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
