"""The package's learned plug-ins against their classical counterparts: accuracy and speed tables.

Stereo (``--disparity onnx``, the bundled ``tiny_stereo.onnx``) against SGBM on the Middlebury 2014
Motorcycle pair (quarter resolution, dense truth): mean absolute error and bad-2px share over the
pixels each method returns, its coverage of the valid truth, and the median time of one 640x512 pair.

Sparse flow (``--flow onnx-sparse``, the bundled ``tiny_sparse_*.onnx``) against pyramidal LK on the
FlyingChairs pair: 400 Shi-Tomasi points (the protocol of ``tests/test_flow.py``), each method's
default configuration, no initial guess; median endpoint error over all points and over the ones
each calls valid; and the median time of ``prepare`` (once per frame) and of one ``track`` call with
1024 points at 640x512.

Run it on a quiet machine (timings are medians of ``--repeats`` runs)::

    python tools/bench_learned.py --repeats 20
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2 as cv
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from amfst_cv.flow import make_flow  # noqa: E402
from amfst_cv.stereo.disparity import make_disparity  # noqa: E402


def read_flo(path: Path) -> np.ndarray:
    with open(path, "rb") as fh:
        if abs(np.fromfile(fh, np.float32, 1)[0] - 202021.25) > 1e-3:
            raise ValueError(f"{path} is not a .flo file")
        w, h = np.fromfile(fh, np.int32, 2)
        return np.fromfile(fh, np.float32, int(w) * int(h) * 2).reshape(h, w, 2)


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def textured_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    tex = cv.imread(str(REPO / "samples" / "surgt" / "texture_left0.jpg"))
    return cv.resize(tex, (w, h), interpolation=cv.INTER_AREA)


def stereo_table(data: Path, repeats: int) -> list[str]:
    folder = data / "middlebury2014_motorcycle_quarter"
    left = cv.imread(str(folder / "motorcycle_left.png"))
    right = cv.imread(str(folder / "motorcycle_right.png"))
    gt = np.load(folder / "motorcycle_disp.npz")["arr_0"]
    finite = np.isfinite(gt)
    big = textured_image(512, 640)
    shifted = np.ascontiguousarray(np.roll(big, -12, axis=1))
    rows = ["| method | mean error px | bad 2 px % | coverage % | ms at 640x512 |", "|---|---|---|---|---|"]
    for name, label in (("sgbm", "SGBM (default, 128 disparities)"), ("onnx", "tiny_stereo.onnx (bundled)")):
        backend = make_disparity(name)
        disp = backend.compute(left, right)
        ok = finite & np.isfinite(disp)
        err = np.abs(disp[ok] - gt[ok])
        ms = median_ms(lambda: backend.compute(big, shifted), repeats)
        rows.append(f"| {label} | {err.mean():.2f} | {100 * (err > 2).mean():.1f} | "
                    f"{100 * ok.sum() / finite.sum():.1f} | {ms:.1f} |")
    return rows


def flow_table(data: Path, repeats: int) -> list[str]:
    folder = data / "flyingchairs_flow_samples"
    img0 = cv.imread(str(folder / "0000000-img0.ppm"))
    img1 = cv.imread(str(folder / "0000000-img1.ppm"))
    gt = read_flo(folder / "0000000-gt.flo")
    grey = cv.cvtColor(img0, cv.COLOR_BGR2GRAY)
    mask = np.zeros_like(grey)
    mask[16:-16, 16:-16] = 255
    pts = cv.goodFeaturesToTrack(grey, 400, 0.01, 6, mask=mask).reshape(-1, 2).astype(np.float32)
    truth = pts + gt[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)]
    big0 = textured_image(512, 640)
    big1 = np.ascontiguousarray(np.roll(big0, 3, axis=1))
    rng = np.random.default_rng(0)
    grid = np.stack([rng.uniform(20, 620, 1024), rng.uniform(20, 490, 1024)], 1).astype(np.float32)
    rows = ["| method | median EPE px (all) | median EPE px (valid) | valid % | prepare ms | track ms (1024 pts) |",
            "|---|---|---|---|---|---|"]
    for name, label in (("lk", "pyramidal LK (default)"), ("onnx-sparse", "tiny_sparse (bundled)")):
        flow = make_flow(name)
        f0, f1 = flow.prepare(img0), flow.prepare(img1)
        out, valid = flow.track(f0, f1, pts)
        err = np.linalg.norm(out - truth, axis=1)
        b0, b1 = flow.prepare(big0), flow.prepare(big1)
        prep = median_ms(lambda: flow.prepare(big0), repeats)
        track = median_ms(lambda: flow.track(b0, b1, grid), repeats)
        rows.append(f"| {label} | {np.median(err):.2f} | {np.median(err[valid]) if valid.any() else float('nan'):.2f} "
                    f"| {100 * valid.mean():.1f} | {prep:.1f} | {track:.1f} |")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--threads", type=int, default=0, help="cv.setNumThreads (0: OpenCV's default)")
    args = p.parse_args(argv)
    if args.threads:
        cv.setNumThreads(args.threads)
    print(f"# cv {cv.__version__}, {args.repeats} repeats, medians")
    print("\n## Stereo: Middlebury 2014 Motorcycle (quarter resolution)\n")
    print("\n".join(stereo_table(args.data, args.repeats)))
    print("\n## Sparse flow: FlyingChairs 0000000, 400 Shi-Tomasi points, no guess\n")
    print("\n".join(flow_table(args.data, args.repeats)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
