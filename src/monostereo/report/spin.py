"""The PNG report of a spin run (matplotlib, Agg backend, written atomically).

``05_report.png`` in the run's output directory, four panels from the stage files:

1. the first frame with the tracks (colour = frames that see each track; the re-measured
   tracks of ``02_tracks.npz`` when the run wrote them);
2. the body points seen along the camera's view (body x, y; colour = |sigma| in mm);
3. the body points from above (body x, z), same colours;
4. per frame: the reprojection RMS (px) of the adjustment, and the angle error (deg)
   against the truth when ``04_accuracy.json`` exists.

Convention: body frame = the lab frame at frame 0 (m); lengths shown in the unit of the run
(m, or L when the scale is unknown).
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (no display, no warnings)
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from monostereo.errors import DataError  # noqa: E402
from monostereo.io.atomic import atomic_path  # noqa: E402

__all__ = ["write_spin_report", "REPORT_NAME"]

#: File name of the report in the output directory.
REPORT_NAME = "05_report.png"


def write_spin_report(out_dir, *, frame0=None, dpi: int = 110) -> Path:
    """Write ``05_report.png`` from the stage files of a spin run in ``out_dir``.

    Parameters
    ----------
    out_dir : path
        The output directory of :func:`monostereo.pipeline.spin.run_spin`.
    frame0 : (rows, cols) array, optional
        The first frame (shown under the tracks); omitted -> the tracks alone.
    dpi : int
        Resolution of the PNG.

    Returns
    -------
    Path
        The PNG.

    Raises
    ------
    DataError
        When a stage file is missing (run the job first).

    Convention: module docstring.
    """
    from monostereo.io.cloud import read_ply

    out = Path(out_dir)
    need = ["01_tracks.npz", "02_spin.json", "03_points.ply"]
    missing = [n for n in need if not (out / n).exists()]
    if missing:
        raise DataError(f"{out}: {', '.join(missing)} missing: run `monostereo spin` into this directory first")
    # the re-measured tracks when the run has them (02_tracks.npz), else the SIFT tracks
    tracks_file = "02_tracks.npz" if (out / "02_tracks.npz").exists() else "01_tracks.npz"
    with np.load(out / tracks_file) as z:
        colrow = z["colrow"]
    spin = json.loads((out / "02_spin.json").read_text())
    cloud = read_ply(out / "03_points.ply")
    acc = json.loads((out / "04_accuracy.json").read_text()) if (out / "04_accuracy.json").exists() else None
    unit = "m" if spin["motion"]["scale_known"] else "L"
    xyz = cloud.xyz
    f = cloud.fields
    sig = np.sqrt(sum(np.asarray(f[k], float) ** 2 for k in ("sigma_x", "sigma_y", "sigma_z"))) if "sigma_x" in f else None

    fig = Figure(figsize=(11, 9), dpi=dpi)
    ax = fig.subplots(2, 2)
    a = ax[0, 0]
    if frame0 is not None:
        a.imshow(np.asarray(frame0), cmap="gray")
    seen = np.all(np.isfinite(colrow), axis=2)
    n_obs = seen.sum(axis=0)
    s0 = seen[0]
    sc = a.scatter(colrow[0, s0, 0], colrow[0, s0, 1], c=n_obs[s0], s=6, cmap="viridis")
    fig.colorbar(sc, ax=a, label="frames per track")
    if frame0 is None:
        a.invert_yaxis()
    kind = "re-measured points" if tracks_file == "02_tracks.npz" else "tracks"
    a.set_title(f"frame 0: {int(s0.sum())} of {colrow.shape[1]} {kind}")
    a.set_xlabel("col (px)")
    a.set_ylabel("row (px)")
    for a, (i, j, name) in zip((ax[0, 1], ax[1, 0]), ((0, 1, "x, y (front)"), (0, 2, "x, z (top)"))):
        if len(xyz):
            c = None if sig is None else 1e3 * sig if unit == "m" else sig
            sc = a.scatter(xyz[:, i], xyz[:, j], c=c, s=5, cmap="magma_r")
            if c is not None:
                fig.colorbar(sc, ax=a, label="|sigma| (mm)" if unit == "m" else "|sigma| (L)")
        a.set_aspect("equal", adjustable="datalim")
        a.set_title(f"{len(xyz)} body points, {name}")
        a.set_xlabel(f"body {'xyz'[i]} ({unit})")
        a.set_ylabel(f"body {'xyz'[j]} ({unit})")
    a = ax[1, 1]
    adj = spin.get("adjustment")
    frames = np.arange(colrow.shape[0])
    if adj is not None:
        rms = np.array([np.nan if v is None else v for v in adj["rms_px_per_frame"]], float)
        a.bar(frames, rms, color="tab:blue", alpha=0.6, label="reprojection RMS (px)")
    a.set_xlabel("frame")
    a.set_ylabel("px")
    title = f"rate {spin['motion']['spin_rate_deg_s']:.5g} deg/s" if spin["motion"]["spin_rate_deg_s"] is not None else "spin"
    if acc is not None and acc.get("angle_error_deg") is not None:
        b = a.twinx()
        b.plot(frames, acc["angle_error_deg"], "o-", color="tab:red", label="angle error (deg)")
        b.set_ylabel("angle error (deg)", color="tab:red")
        title += f"; axis error {acc['axis_direction_error_deg']:.3f} deg"
    chk = spin.get("fixed_axis_check")
    if chk is not None and not chk["consistent"]:
        title += f"\nNOT A FIXED AXIS: halves {chk['axis_drift_deg']:.2g} deg apart"
    a.set_title(title)
    a.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = out / REPORT_NAME
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
