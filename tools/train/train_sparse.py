"""Train the SENDD-like sparse flow pair and export ``tiny_sparse_encoder.onnx`` / ``tiny_sparse_points.onnx``.

Data: layered two-frame scenes cut from real textures (affine motion per
layer, exact truth and occlusion) and frame pairs 1-4 frames apart from
``amfst_cv.synth`` clips (easy and hard presets) with their tissue tracks.
Each point gets an initial guess as the tracker gives one: its source position
(no motion known) for 30 % of the points, else the truth plus Gaussian noise
of up to 6 px. Loss: L1 endpoint error of every stage (weights rising to the
last) on points visible in the second frame, plus binary cross-entropy of the
confidence against "visible and within 1 px" at the last stage.

Example (about 50 min on one core of this machine)::

    python tools/train/train_sparse.py --steps 6000
"""
from __future__ import annotations

import json
import time

import numpy as np

from common import (base_parser, export_onnx, load_checkpoint, lr_at, save_checkpoint, seed_everything,
                    step_rng, torch)
import data
from nets import TinySparseEncoder, TinySparsePoints

F = torch.nn.functional

STAGE_WEIGHTS = (0.3, 0.5, 0.8, 1.0)
GOOD_PX = 1.0
ZERO_GUESS_SHARE = 0.3
GUESS_NOISE_MAX_PX = 6.0


def batch(rng, textures, bank, *, size: int, crop_hw: tuple[int, int], points: int):
    h, w = crop_hw
    im0, im1, src, dst, vis, guess = [], [], [], [], [], []
    from_clips = rng.random() < 0.5
    for _ in range(size):
        while True:
            if from_clips:
                a, b, s, d, v = bank.sample(rng, h, w, max_gap=4)
            else:
                a, b, s, d, v = data.layered_flow(rng, textures, h, w, max_motion_px=float(rng.uniform(4, 40)),
                                                  n_points=points)
            if len(s) >= points // 2:
                break
        pick = rng.choice(len(s), points, replace=len(s) < points)
        s, d, v = s[pick], d[pick], v[pick]
        sigma = rng.uniform(0, GUESS_NOISE_MAX_PX)
        g = d + rng.normal(0, sigma, d.shape).astype(np.float32)
        zero = rng.random(points) < ZERO_GUESS_SHARE
        g[zero] = s[zero]
        strength = rng.uniform(0.3, 1.0)
        im0.append(data.photometric(rng, a, strength=strength))
        im1.append(data.photometric(rng, b, strength=strength))
        src.append(s), dst.append(d), vis.append(v), guess.append(g)

    def rgb(images):
        return torch.from_numpy(np.stack(images)[..., ::-1].transpose(0, 3, 1, 2).astype(np.float32))

    def t(x):
        return torch.from_numpy(np.stack(x))

    return rgb(im0), rgb(im1), t(src), t(dst), t(vis), t(guess)


class Unbatched(torch.nn.Module):
    """The encoder on one image, its maps without the batch axis (the ``sparse-encoder`` contract's layout)."""

    def __init__(self, encoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, image):
        return tuple(f[0] for f in self.encoder(image))


#: The encoder's outputs, fed to the point graph as src_<name> / dst_<name>.
FEATURES = ("f2", "f4", "f8")


def export_sparse(enc, head, encoder_path, points_path, *, doc_encoder: str, doc_points: str) -> tuple[str, str]:
    """Export the pair in the ``sparse-encoder`` / ``sparse-points`` contracts (any H, W and N); their SHA-256."""
    enc.eval(), head.eval()
    image = torch.zeros(1, 3, 64, 96)
    sha_e = export_onnx(Unbatched(enc), (image,), encoder_path, input_names=("image",), output_names=FEATURES,
                        dynamic_axes={"image": {2: "H", 3: "W"},
                                      **{n: {0: f"{n}_h", 1: f"{n}_w"} for n in FEATURES}},
                        doc=doc_encoder)
    with torch.no_grad():
        feats = Unbatched(enc)(image)
    pts = torch.tensor([[10.0, 12.0], [40.0, 30.0]])
    inputs = [f"src_{n}" for n in FEATURES] + [f"dst_{n}" for n in FEATURES] + ["src_points", "init_points"]
    sha_p = export_onnx(head, (*feats, *feats, pts, pts), points_path, input_names=inputs,
                        output_names=("dst_points", "confidence"),
                        dynamic_axes={**{f"{side}_{n}": {0: f"{n}_h", 1: f"{n}_w"} for side in ("src", "dst")
                                         for n in FEATURES},
                                      "src_points": {0: "N"}, "init_points": {0: "N"},
                                      "dst_points": {0: "N"}, "confidence": {0: "N"}},
                        doc=doc_points)
    return sha_e, sha_p


def main() -> None:
    p = base_parser(__doc__.splitlines()[0], steps=6000, out="sparse", export="tiny_sparse_encoder.onnx")
    p.add_argument("--export-points", default=None, help="point graph file (default: beside --export)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--points", type=int, default=96)
    p.add_argument("--crop", default="192x256", help="training crop HxW (multiples of 8)")
    args = p.parse_args()
    crop_hw = tuple(int(v) for v in args.crop.split("x"))
    seed_everything(args.seed, args.threads)
    enc, head = TinySparseEncoder(), TinySparsePoints()
    modules = {"encoder": enc, "points": head}
    opt = torch.optim.Adam(list(enc.parameters()) + list(head.parameters()), lr=args.lr)
    ckpt = args.out / "checkpoint.pt"
    start = 0
    if ckpt.exists() and not args.fresh:
        start = load_checkpoint(ckpt, modules, opt)
    textures = data.load_textures(args.data)
    bank = data.SynthTrackBank(np.random.default_rng([args.seed, 10**9]), clips=4, frames_per_clip=40,
                               n_points=1500)
    from tqdm import tqdm
    bar = tqdm(range(start, args.steps), initial=start, total=args.steps, disable=args.quiet, desc="sparse")
    t0 = time.time()
    log = []
    for step in bar:
        rng = step_rng(args.seed, step)
        im0, im1, src, dst, vis, guess = batch(rng, textures, bank, size=args.batch, crop_hw=crop_hw,
                                               points=args.points)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args.steps, args.lr)
        f0, f1 = enc(im0), enc(im1)
        outs, conf_logit = head(*f0, *f1, src, guess, all_outputs=True)
        v = vis.float()
        nv = v.sum().clamp(min=1.0)
        loss = 0.0
        for wgt, out in zip(STAGE_WEIGHTS, outs):
            err = (out - dst).abs().sum(-1).clamp(max=50.0)
            loss = loss + wgt * (err * v).sum() / nv
        final = torch.linalg.norm(outs[-1] - dst, dim=-1).detach()
        target = (vis & (final < GOOD_PX)).float()
        loss = loss + F.binary_cross_entropy_with_logits(conf_logit, target)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(list(enc.parameters()) + list(head.parameters()), 10.0)
        opt.step()
        bar.set_postfix(loss=f"{loss.item():.3f}", epe=f"{float((final * v).sum() / nv):.2f}")
        if step % 50 == 0:
            log.append({"step": step, "loss": float(loss.item()), "epe_px": float((final * v).sum() / nv)})
        if (step + 1) % args.checkpoint_every == 0 or step + 1 == args.steps:
            save_checkpoint(ckpt, modules, opt, step + 1)
        if args.stop_at is not None and step + 1 >= args.stop_at:
            save_checkpoint(ckpt, modules, opt, step + 1)
            (args.out / "log.json").write_text(json.dumps(log))
            return
    wall = time.time() - t0
    points_path = args.export.with_name(args.export_points or "tiny_sparse_points.onnx")
    sha_e, sha_p = export_sparse(enc, head, args.export, points_path,
                                 doc_encoder=f"TinySparseEncoder, seed {args.seed}, {args.steps} steps",
                                 doc_points=f"TinySparsePoints, seed {args.seed}, {args.steps} steps")
    result = {"steps": args.steps, "seed": args.seed, "threads": args.threads, "wall_s_this_run": round(wall, 1),
              "sha256": {"encoder": sha_e, "points": sha_p}, "loss_log": log[-5:]}
    (args.out / "result.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
