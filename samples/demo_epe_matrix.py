#!/usr/bin/env python3
"""Teaching demo: what A-MFST looks at, frame by frame, while an instrument passes over the tissue.

For every frame ``t`` A-MFST tracks each point forward from a few earlier frames ``f`` (the reliable
set ``R`` plus ``t-1``) and back again. The forward-backward endpoint error

    E[f, p] = || z_f(p) - x_f(p) ||,   z_f = backward(forward(x_f))

is small when the flow from ``f`` is consistent, and large when the point is hidden in ``t`` (the
instrument covers it, so the forward track lands on the instrument and the backward track does not
come home). Each point takes the frame with the smallest ``E`` (its *chosen frame*); when even that
is above ``tau_px`` the point is declared occluded and keeps its last position. After each frame the
set ``R`` is updated to the ``k - 1`` frames that minimise the summed error of all points.

The picture (one PNG) shows, on a synthetic clip with exact ground truth (``amfst_cv.synth``):

1. the frame where most points are under the instrument, annotated (red = visible, hollow = occluded),
   with the true instrument outline;
2. that frame's EPE matrix ``E[f, p]`` (rows: back-checked frames, columns: points), log colour,
   the chosen frame of each point marked, candidates whose prediction fell in the instrument mask
   crossed out, points the ground truth says are hidden marked below;
3. the chosen frame per point over time, as the age ``t - f*`` (dark = from long ago, i.e. a point
   re-anchored on a frame from before the occlusion; grey = held while occluded);
4. the reliable set ``R`` over time (one dot per frame kept), and the true and detected fraction of
   occluded points.

Run::

    python samples/demo_epe_matrix.py                     # writes out/demo_epe_matrix.png
    python samples/demo_epe_matrix.py --frames 60 --k 4 --out /tmp/epe.png
    python samples/demo_epe_matrix.py --mask none        # forward-backward consistency alone

By default the tracker gets the clip's true instrument mask (what a perfect segmenter would give,
SPEC 4.6). With ``--mask none`` you can see the failure the mask prevents: a point the instrument
slides over is often tracked *on the instrument* with a small, self-consistent ``E`` from ``t-1``,
and is dragged along until the back-check from an older reliable frame disagrees.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # file output only, no window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from amfst_cv import pipeline  # noqa: E402
from amfst_cv.io.annotate import AnnotationStyle, draw_tracks  # noqa: E402
from amfst_cv.io.atomic import atomic_write_path  # noqa: E402
from amfst_cv.synth import SynthConfig, SyntheticClip  # noqa: E402
from amfst_cv.tracking import make_tracker  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=60, help="clip length (default 60)")
    p.add_argument("--points", type=int, default=48, help="tracked points (default 48)")
    p.add_argument("--k", type=int, default=4, help="A-MFST k: |R| = k - 1 reliable frames plus t-1 (default 4)")
    p.add_argument("--tau-px", type=float, default=2.0, help="occlusion threshold on E, pixels (default 2)")
    p.add_argument("--seed", type=int, default=1, help="synthetic clip seed (default 1)")
    p.add_argument("--mask", choices=("truth", "none"), default="truth",
                   help="instrument mask given to the tracker: the clip's true mask, as a perfect segmenter "
                        "would give (default), or none (forward-backward consistency alone)")
    p.add_argument("--out", default="out/demo_epe_matrix.png", help="output PNG (default out/demo_epe_matrix.png)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    clip = SyntheticClip(SynthConfig.small(seed=args.seed, n_frames=args.frames, width_px=320, height_px=256,
                                           n_points=args.points, n_passes=1))
    truth_occ = np.asarray(clip.occluded)            # (T, N) bool
    tracker = make_tracker("amfst", k=args.k, config={"tau_px": args.tau_px})

    steps = []
    masks = (clip.mask(t) for t in range(clip.n_frames)) if args.mask == "truth" else None
    for r in pipeline.run(clip.frames(), clip.query_xy, tracker, masks=masks):   # the package's per-frame loop
        steps.append(r.step)
        print(f"\rtracked frame {r.index + 1}/{clip.n_frames}", end="", file=sys.stderr)
    print(file=sys.stderr)

    t_star = int(np.argmax(truth_occ.sum(axis=1)))   # the frame with most points under the instrument
    step = steps[t_star]
    n = clip.query_xy.shape[0]
    order = np.argsort(truth_occ[t_star], kind="stable")   # visible points left, hidden right
    fig = plt.figure(figsize=(14, 9.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 2)

    # 1. the frame, annotated
    ax = fig.add_subplot(grid[0, 0])
    lo = max(0, t_star - 10)
    trail_xy = np.stack([s.positions_xy for s in steps[lo:t_star + 1]])
    trail_vis = np.stack([s.visible for s in steps[lo:t_star + 1]])
    img = draw_tracks(clip.frame(t_star), trail_xy, trail_vis, style=AnnotationStyle(show_text=False))
    ax.imshow(img[..., ::-1])
    ax.contour(clip.mask(t_star), levels=[0.5], colors="yellow", linewidths=1.0)
    ax.set_title(f"frame {t_star}: {int(step.visible.sum())} visible, {int((~step.visible).sum())} occluded "
                 f"(truth: {int(truth_occ[t_star].sum())} hidden; yellow = instrument)")
    ax.axis("off")

    # 2. the EPE matrix at that frame
    ax = fig.add_subplot(grid[0, 1])
    epe = np.where(np.isfinite(step.epe_matrix), step.epe_matrix, np.nan)[:, order]
    shown = np.log10(np.clip(epe, 1e-2, 1e3))
    im = ax.imshow(shown, aspect="auto", cmap="viridis", interpolation="nearest")
    cbar = fig.colorbar(im, ax=ax, label="E [px]")
    ticks = np.array([0.01, 0.1, 1, args.tau_px, 10, 100])
    cbar.set_ticks(np.log10(ticks))
    cbar.set_ticklabels([f"{v:g}" + (" (tau)" if v == args.tau_px else "") for v in ticks])
    rows = {int(f): r for r, f in enumerate(step.candidate_frames)}
    chosen_cols = [c for c, p in enumerate(order) if step.visible[p]]
    chosen_rows = [rows[int(step.source_frame[order[c]])] for c in chosen_cols]
    ax.scatter(chosen_cols, chosen_rows, marker="o", s=18, facecolors="none", edgecolors="red",
               label="chosen frame f*(p)")
    hidden = np.flatnonzero(truth_occ[t_star][order])
    ax.scatter(hidden, np.full(hidden.size, len(rows) - 0.4), marker="s", s=10, color="black",
               label="hidden (truth)", clip_on=False)
    ax.set_yticks(range(len(rows)), [f"f = {f}" for f in step.candidate_frames])
    ax.set_xlabel("point (visible in truth on the left, hidden on the right)")
    if step.mask_matrix is not None:   # predictions that fell in the instrument mask: excluded candidates
        fr, pc = np.nonzero(step.mask_matrix[:, order])
        ax.scatter(pc, fr, marker="x", s=14, color="white", label="prediction in mask (excluded)")
    ax.set_title(f"EPE matrix E[f, p] at frame {t_star}: rows = R + [t-1] (mask: {args.mask})")
    ax.legend(loc="upper left", fontsize=8)

    # 3. chosen frame per point over time (age t - f*)
    ax = fig.add_subplot(grid[1, 0])
    src = np.stack([s.source_frame for s in steps]).astype(float)     # (T, N), -1 = held
    age = np.arange(len(steps))[:, None] - src
    age[src < 0] = np.nan
    cmap = plt.get_cmap("magma_r").with_extremes(bad="0.75")
    im = ax.imshow(age.T, aspect="auto", cmap=cmap, interpolation="nearest", vmin=0,
                   vmax=max(2.0, float(np.nanmax(age))))
    fig.colorbar(im, ax=ax, label="t - f*  [frames]  (grey: occluded, held)")
    ax.contour(truth_occ.T, levels=[0.5], colors="cyan", linewidths=0.8)
    ax.set_xlabel("frame t")
    ax.set_ylabel("point")
    ax.set_title("chosen frame per point over time (cyan outline: truly hidden)")

    # 4. reliable set over time, and occlusion fractions
    ax = fig.add_subplot(grid[1, 1])
    for s in steps:
        ax.scatter(np.full(len(s.reliable_frames), s.frame_index), s.reliable_frames, s=6, color="tab:blue")
    ax.plot([0, len(steps) - 1], [0, len(steps) - 1], color="0.8", lw=0.8, label="f = t")
    ax.set_xlabel("frame t")
    ax.set_ylabel("frames in the reliable set R", color="tab:blue")
    ax.set_title(f"reliable set R (k = {args.k}) and occlusion over time")
    ax2 = ax.twinx()
    ax2.plot(truth_occ.mean(axis=1), color="black", lw=1.5, label="hidden (truth)")
    ax2.plot(1 - np.stack([s.visible for s in steps]).mean(axis=1), color="red", lw=1.2, ls="--",
             label="occluded (A-MFST)")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("fraction of points")
    ax2.legend(loc="upper right", fontsize=8)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    print(f"wrote {out} (frame {t_star}: {int(truth_occ[t_star].sum())}/{n} points hidden by the instrument)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
