"""A strip's pair DEMs before the cleaning: the seam check, each pair against the truth by the cells'
distance from the edge of its ground, the islands.

Usage::

    .venv/bin/python scripts/strip_edge_rings.py OUT

``OUT`` is the output folder of ``monostereo reconstruct STRIP_JOB.toml --out OUT`` of a job with
``[truth]`` (``monostereo simulate --default --strip 12``): its stage-5 records (each pair's DEM as
gridded, before ``products.fusion.clean_pair_dem``) and ``truth_on_grid.npy``. It prints

* the seam check (the largest mean difference of neighbouring couples over its NMAD, per span) of
  the pairs fused without the cleaning (``fuse_pair_dems(..., clean=False)``), and the largest
  couple of each span (mean, median, NMAD of the difference);
* over the pairs, the range of each pair's NMAD and mean error against the truth on the cells at
  city-block distance 1 (the outermost ring, the one ``clean_pair_dem`` erodes), 2 and >= 5 from the edge of the pair's ground (its
  parts of at least 5 % of its cells, as ``clean_pair_dem`` keeps);
* the islands (the parts below 5 %): their number of cells with a truth and their largest errors.

docs/strips.md ("Seams: what they were, and the fix") quotes its output for the 256 px and 512 px
strips.
"""
import sys
from pathlib import Path
import numpy as np
from scipy import ndimage
from monostereo.pipeline.stages import load_stage
from monostereo.pipeline.strip import DenseRecord
from monostereo.products.fusion import fuse_pair_dems, nmad, pair_differences, seam_statistics

out = Path(sys.argv[1]) if len(sys.argv) > 1 else sys.exit(__doc__)
dense = load_stage(out, 5, "dense", DenseRecord)
pairs = [tuple(p) for p in dense.pairs]
truth = np.load(out / "truth_on_grid.npy").astype(float)
fu = fuse_pair_dems(dense.z, dense.sigma, pairs, clean=False)
diffs = pair_differences(fu.corrected, pairs)
st = seam_statistics(diffs)
print("unclean seam by span", {k: round(v, 3) for k, v in st["seam_max_abs_mean_over_nmad_by_span"].items()})
nb = [d for d in diffs if d["neighbours"]]
names = [f"F{k + 1:02d}" for k in range(max(max(p) for p in pairs) + 1)]
for span in (1, 2):
    c = [d for d in nb if pairs[d["a"]][1] - pairs[d["a"]][0] == span]
    d = max(c, key=lambda d: abs(d["mean_m"]) / d["nmad_m"])
    a, b = ("-".join(names[k] for k in pairs[d[x]]) for x in ("a", "b"))
    print(f"  span {span}, the largest: {a} against {b}: mean {d['mean_m']:+.1f} m, median {d['median_m']:+.1f} m, "
          f"NMAD {d['nmad_m']:.1f} m")
rings = {1: [], 2: [], 5: []}
isl = []
for p in range(len(pairs)):
    z = dense.z[p]
    have = np.isfinite(z)
    lab, n = ndimage.label(have)
    sizes = ndimage.sum(have, lab, np.arange(1, n + 1))
    main = np.r_[False, sizes >= 0.05 * have.sum()][lab]
    e = z - truth
    island = have & ~main & np.isfinite(truth)
    if island.any():
        isl.extend(e[island].tolist())
    dist = ndimage.distance_transform_cdt(np.pad(main, 1), metric="taxicab")[1:-1, 1:-1]
    for k, sel in ((1, dist == 1), (2, dist == 2), (5, dist >= 5)):
        m = sel & np.isfinite(truth)
        if m.sum() > 10:
            rings[k].append((nmad(e[m]), np.mean(e[m])))
for k, v in rings.items():
    v = np.array(v)
    print(f"distance {k}{'+' if k == 5 else ''}: NMAD {v[:, 0].min():.0f}-{v[:, 0].max():.0f} m, "
          f"mean {v[:, 1].min():+.0f} ... {v[:, 1].max():+.0f} m")
isl = np.array(isl)
print(f"islands: {isl.size} cells" + (f", errors {isl.min():+.0f} ... {isl.max():+.0f} m" if isl.size else ""))
