"""Train the tiny stereo net and export it as ``amfst_cv/models/tiny_stereo.onnx`` (contract ``stereo``).

Data: layered stereo scenes cut from real textures (exact disparity and
occlusions) and ``amfst_cv.synth`` stereo frames (easy and hard presets),
each view augmented on its own. Loss: smooth L1 on the full-resolution
disparity plus half of it on the 1/4-resolution soft-argmin, where the truth
is inside ``[0, max_disp_px)``.

Example (the shipped file: 60 min on one core of this machine)::

    python tools/train/train_stereo.py --steps 7000

The run resumes from ``--out/checkpoint.pt`` unless ``--fresh``; at the end it
exports the ONNX file and prints the Middlebury error (never used to choose
anything).
"""
from __future__ import annotations

import json
import time

import numpy as np

from common import (REPO, base_parser, export_onnx, load_checkpoint, lr_at, save_checkpoint, seed_everything,
                    step_rng, torch)
import data
from nets import TinyStereoNet, TinyStereoNetFast

#: ``--net`` choices: the shipped fast net, and the first one (kept to reproduce the earlier file)
NETS = {"fast": TinyStereoNetFast, "v1": TinyStereoNet}

F = torch.nn.functional

MAX_DISP_PX = 128
#: Weight of the cost-volume cross-entropy (matching as classification: a far stronger signal early on
#: than the soft-argmin's regression alone, which left the volume multi-modal).
CE_WEIGHT = 1.0


def volume_cross_entropy(logits, gt):
    """Cross-entropy of the 1/4-resolution disparity logits against the truth as a two-hot distribution.

    The truth at 1/4 resolution is the full-resolution value at each 4x4 cell's pixel (2, 2), divided
    by 4; it is split between the two bins around it (sub-pixel), so the expected value is exact.
    """
    d = gt[:, :, 2::4, 2::4] / 4.0
    n_bins = logits.shape[1]
    valid = (d >= 0) & (d < n_bins - 1)
    d = d.clamp(0, n_bins - 1.001)
    lo = d.floor()
    frac = d - lo
    logp = torch.log_softmax(logits, 1)
    lo_l = lo.long()
    nll = -(logp.gather(1, lo_l) * (1 - frac) + logp.gather(1, lo_l + 1) * frac)
    return nll[valid].mean()


def batch(rng: np.random.Generator, textures, bank, *, size: int, crop_hw: tuple[int, int]):
    h, w = crop_hw
    lefts, rights, disps = [], [], []
    for _ in range(size):
        if rng.random() < 0.35:
            left, right, disp = bank.sample(rng, h, w)
        else:
            left, right, disp = data.layered_stereo(rng, textures, h, w,
                                                    max_disp_px=float(rng.uniform(8, MAX_DISP_PX - 16)))
        strength = rng.uniform(0.3, 1.0)
        lefts.append(data.photometric(rng, left, strength=strength))
        rights.append(data.photometric(rng, right, strength=strength))
        disps.append(disp)

    def rgb(images):
        return torch.from_numpy(np.stack(images)[..., ::-1].transpose(0, 3, 1, 2).astype(np.float32))

    return rgb(lefts), rgb(rights), torch.from_numpy(np.stack(disps)[:, None])


def middlebury_error(net, data_dir) -> dict:
    import cv2 as cv
    folder = data_dir / "middlebury2014_motorcycle_quarter"
    if not folder.is_dir():
        return {}
    left = cv.imread(str(folder / "motorcycle_left.png"))
    right = cv.imread(str(folder / "motorcycle_right.png"))
    gt = np.load(folder / "motorcycle_disp.npz")["arr_0"]
    h, w = gt.shape
    ph, pw = -h % 8, -w % 8

    def t(img):
        img = cv.copyMakeBorder(img, 0, ph, 0, pw, cv.BORDER_REPLICATE)
        return torch.from_numpy(img[..., ::-1].transpose(2, 0, 1)[None].astype(np.float32))

    with torch.no_grad():
        d = net.eval()(t(left), t(right))[0, 0, :h, :w].numpy()
    net.train()
    truth = np.isfinite(gt)
    ok = truth & np.isfinite(d)   # the model marks unclear matches invalid (NaN), as SGBM does
    err = np.abs(d[ok] - gt[ok])
    return {"mean_px": float(err.mean()), "bad2_pct": float(100 * (err > 2).mean()),
            "coverage_pct": float(100 * ok.sum() / truth.sum())}


def export_stereo(net, path, *, doc: str) -> str:
    """Export ``net`` in the stereo contract (``left``, ``right`` -> ``disparity``, any H and W); its SHA-256."""
    example = torch.zeros(1, 3, 64, 96)
    return export_onnx(net, (example, example), path, input_names=("left", "right"), output_names=("disparity",),
                       dynamic_axes={"left": {2: "H", 3: "W"}, "right": {2: "H", 3: "W"},
                                     "disparity": {2: "H", 3: "W"}}, doc=doc)


def main() -> None:
    p = base_parser(__doc__.splitlines()[0], steps=7000, out="stereo", export="tiny_stereo.onnx")
    p.add_argument("--batch", type=int, default=6)
    p.add_argument("--crop", default="128x320", help="training crop HxW (multiples of 8)")
    p.add_argument("--net", choices=sorted(NETS), default="fast", help="architecture (default fast)")
    args = p.parse_args()
    crop_hw = tuple(int(v) for v in args.crop.split("x"))
    seed_everything(args.seed, args.threads)
    net = NETS[args.net](MAX_DISP_PX)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    ckpt = args.out / "checkpoint.pt"
    start = 0
    if ckpt.exists() and not args.fresh:
        start = load_checkpoint(ckpt, {"net": net}, opt)
    textures = data.load_textures(args.data)
    bank = data.SynthStereoBank(np.random.default_rng([args.seed, 10**9]), clips=4, frames_per_clip=10)
    from tqdm import tqdm
    bar = tqdm(range(start, args.steps), initial=start, total=args.steps, disable=args.quiet, desc="stereo")
    t0 = time.time()
    log = []
    for step in bar:
        rng = step_rng(args.seed, step)
        left, right, gt = batch(rng, textures, bank, size=args.batch, crop_hw=crop_hw)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args.steps, args.lr)
        d1, d4, logits = net(left, right, all_outputs=True)
        valid = (gt >= 0) & (gt < MAX_DISP_PX - 1)
        loss = F.smooth_l1_loss(d1[valid], gt[valid]) + 0.5 * F.smooth_l1_loss(d4[valid], gt[valid]) \
            + CE_WEIGHT * volume_cross_entropy(logits, gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        bar.set_postfix(loss=f"{loss.item():.3f}")
        if step % 50 == 0:
            log.append({"step": step, "loss": float(loss.item())})
        if (step + 1) % args.checkpoint_every == 0 or step + 1 == args.steps:
            save_checkpoint(ckpt, {"net": net}, opt, step + 1)
        if args.stop_at is not None and step + 1 >= args.stop_at:
            save_checkpoint(ckpt, {"net": net}, opt, step + 1)
            return
    wall = time.time() - t0
    net.eval()
    doc = f"{NETS[args.net].__name__}, max disparity {MAX_DISP_PX} px, seed {args.seed}, {args.steps} steps"
    sha = export_stereo(net, args.export, doc=doc)
    result = {"steps": args.steps, "seed": args.seed, "threads": args.threads, "wall_s_this_run": round(wall, 1),
              "onnx": str(args.export.relative_to(REPO) if args.export.is_relative_to(REPO) else args.export),
              "sha256": sha, "middlebury": middlebury_error(net, args.data), "loss_log": log[-5:]}
    (args.out / "result.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "loss_log"}, indent=1))


if __name__ == "__main__":
    main()
