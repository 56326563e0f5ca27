"""Score the shipped stereo weights under each invalidation rule: held-out synthetic scenes, then Middlebury.

The weights are read back from the ONNX file's initialisers (``net.*``) into
:class:`nets.TinyStereoNetFast`, so no checkpoint is needed. Each rule is a
variant of the net's post-processing (the weights are the same):

- ``mass``: NaN where less than ``MIN_MASS`` of the matching distribution lies
  near its peak (the file shipped before the left-right check);
- ``mass+lr``: also NaN where the left and right views disagree by more than
  ``LR_MAX_BINS`` bins (``TinyStereoNetFast.left_right_consistent``);
- ``none``: every pixel.

The held-out scenes are drawn as in training (layered real-texture scenes and
``amfst_cv.synth`` stereo frames, photometric augmentation) from random
streams the training never used (``[seed, 10**8 + i]`` and a synth bank of its
own). The Middlebury rows come after and choose nothing.

Example::

    python tools/train/eval_stereo.py --scenes 30
    python tools/train/eval_stereo.py --scenes 0 --export amfst_cv/models/tiny_stereo.onnx   # re-export

``--export`` writes the weights again with the net's default rules (today ``mass+lr``), as
``train_stereo.py`` exports them at the end of a run; the file's ``doc_string`` is kept.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import REPO, seed_everything, torch  # noqa: E402
import data  # noqa: E402
from nets import LR_MAX_BINS, MIN_MASS, TinyStereoNetFast  # noqa: E402
from train_stereo import MAX_DISP_PX, batch, export_stereo, middlebury_error  # noqa: E402

VARIANTS = {"mass": dict(min_mass=MIN_MASS, lr_max_bins=None),
            "mass+lr": dict(min_mass=MIN_MASS, lr_max_bins=LR_MAX_BINS),
            "none": dict(min_mass=0.0, lr_max_bins=None)}


def load_from_onnx(path: Path, **rules) -> TinyStereoNetFast:
    """A :class:`TinyStereoNetFast` holding the weights of the exported file ``path``."""
    import onnx
    from onnx import numpy_helper

    net = TinyStereoNetFast(MAX_DISP_PX, **rules)
    stored = {i.name[len("net."):]: torch.from_numpy(numpy_helper.to_array(i).copy())
              for i in onnx.load(str(path)).graph.initializer if i.name.startswith("net.")}
    net.load_state_dict(stored, strict=True)
    return net.eval()


def reexport(model: Path, out: Path) -> None:
    """Export the weights of ``model`` again with :class:`TinyStereoNetFast`'s default rules."""
    import onnx

    doc = onnx.load(str(model)).doc_string
    net = load_from_onnx(model)  # the constructor's defaults: the rules a training run exports
    sha = export_stereo(net, out, doc=doc)
    print(f"wrote {out} (sha256 {sha})")


def score(d: np.ndarray, gt: np.ndarray) -> tuple[float, int, int, int]:
    """(sum of absolute errors, pixels scored, pixels over 2 px, pixels with truth) over valid truth."""
    truth = (gt >= 0) & (gt < MAX_DISP_PX - 1)
    ok = truth & np.isfinite(d)
    err = np.abs(d[ok] - gt[ok])
    return float(err.sum()), int(ok.sum()), int((err > 2).sum()), int(truth.sum())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=REPO / "amfst_cv" / "models" / "tiny_stereo.onnx")
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    p.add_argument("--scenes", type=int, default=30)
    p.add_argument("--crop", default="256x448", help="held-out scene size HxW (multiples of 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--export", type=Path, default=None,
                   help="also write the weights with the net's default rules to this ONNX file")
    args = p.parse_args()
    if args.export is not None:
        reexport(args.model, args.export)
    if args.scenes <= 0:
        return
    seed_everything(args.seed, 1)
    crop_hw = tuple(int(v) for v in args.crop.split("x"))
    nets = {name: load_from_onnx(args.model, **rules) for name, rules in VARIANTS.items()}
    textures = data.load_textures(args.data)
    bank = data.SynthStereoBank(np.random.default_rng([args.seed, 10**9 + 1]), clips=2, frames_per_clip=10)
    totals = {name: np.zeros(4) for name in nets}
    with torch.no_grad():
        for i in range(args.scenes):
            left, right, gt = batch(np.random.default_rng([args.seed, 10**8 + i]), textures, bank, size=1,
                                    crop_hw=crop_hw)
            for name, net in nets.items():
                totals[name] += score(net(left, right)[0, 0].numpy(), gt[0, 0].numpy())
    print(f"## Held-out synthetic scenes ({args.scenes}, {crop_hw[0]}x{crop_hw[1]})\n")
    print("| rule | mean error px | bad 2 px % | coverage % |\n|---|---|---|---|")
    for name, (err, n, bad, truth) in totals.items():
        print(f"| {name} | {err / n:.3f} | {100 * bad / n:.1f} | {100 * n / truth:.1f} |")
    print("\n## Middlebury 2014 Motorcycle, quarter resolution (chooses nothing)\n")
    print("| rule | mean error px | bad 2 px % | coverage % |\n|---|---|---|---|")
    for name, net in nets.items():
        m = middlebury_error(net, args.data)
        if not m:
            print(f"| {name} | (no Middlebury pair in {args.data}) | | |")
            continue
        print(f"| {name} | {m['mean_px']:.3f} | {m['bad2_pct']:.1f} | {m['coverage_pct']:.1f} |")


if __name__ == "__main__":
    main()
