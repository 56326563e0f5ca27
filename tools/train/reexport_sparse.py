"""Export the weights of a ``tiny_sparse`` pair again in the current layout, and check the answers agree.

The weights of both graphs are read back from the files' ONNX initialisers (the
encoder's by name, the point head's ``Linear`` layers as the exporter stored
them: transposed ``MatMul`` operands, in layer order, with one soft-argmax
temperature per stage). They are loaded into :class:`TinySparseEncoder` and
:class:`TinySparsePoints` and exported with ``train_sparse.export_sparse``, so
the pair gets the layout the training code exports today (padded channels-last
maps, see ``nets.TinySparseEncoder``) without training again.

Before anything is written, both pairs run in onnxruntime on two frames of a
generated clip with 1024 points and guesses, and the script stops if the point
answers differ by more than ``MAX_DIFF_PX``.

Example (the shipped pair, in place)::

    python tools/train/reexport_sparse.py
"""
from __future__ import annotations

import argparse
import hashlib
import tempfile
from pathlib import Path

import numpy as np

from common import REPO, torch
from nets import STAGES, TinySparseEncoder, TinySparsePoints
from train_sparse import export_sparse

MODELS = REPO / "amfst_cv" / "models"
#: The two pairs must agree to this, pixels (float rounding of the same arithmetic in another order).
MAX_DIFF_PX = 1e-3


def load_pair(encoder_path: Path, points_path: Path) -> tuple[TinySparseEncoder, TinySparsePoints]:
    """The torch modules holding the weights of an exported pair (either layout)."""
    import onnx
    from onnx import numpy_helper

    enc, head = TinySparseEncoder(), TinySparsePoints()
    stored = {i.name[len("net.encoder."):]: torch.from_numpy(numpy_helper.to_array(i).copy())
              for i in onnx.load(str(encoder_path)).graph.initializer}
    enc.load_state_dict(stored, strict=True)
    arrays = {i.name: numpy_helper.to_array(i).copy() for i in onnx.load(str(points_path)).graph.initializer}
    temperatures = [float(a) for n, a in arrays.items() if n.startswith("onnx::Exp")]
    layers = (0, 2, 4)
    names = [f"heads.{i}.{layer}" for i in range(len(STAGES)) for layer in layers]
    if all(f"net.{n}.weight" in arrays for n in names):
        # the lean export (unbatched 2-D points): each Linear is a Gemm holding its weight by name
        weights = [arrays[f"net.{n}.weight"] for n in names]
    else:
        # the first export (3-D points): each Linear is a MatMul of the transposed weight, in layer order
        weights = [a.T for n, a in arrays.items() if n.startswith("onnx::MatMul")]
    if len(weights) != len(names) or len(temperatures) != len(STAGES):
        raise SystemExit(f"{points_path}: {len(weights)} Linear weights and {len(temperatures)} temperature "
                         f"initialisers; a TinySparsePoints export has {len(names)} and {len(STAGES)}")
    state = {k: v for k, v in head.state_dict().items() if k.startswith("off")}  # fixed window offsets
    for n, w in zip(names, weights):
        state[f"{n}.weight"] = torch.from_numpy(w.copy())
        state[f"{n}.bias"] = torch.from_numpy(arrays[f"net.{n}.bias"])
    state["log_temperature"] = torch.tensor(temperatures)
    head.load_state_dict(state, strict=True)  # strict: the shapes must be the net's
    return enc.eval(), head.eval()


def answers(encoder: bytes, points: bytes, frames, pts: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """``dst_points`` ``(N, 2)`` of a pair (file bytes) from ``frames[0]`` to ``frames[1]``."""
    from amfst_cv import onnx as amfst_onnx
    import onnxruntime as ort

    enc = ort.InferenceSession(encoder, providers=["CPUExecutionProvider"])
    head = ort.InferenceSession(points, providers=["CPUExecutionProvider"])
    names = [o.name for o in enc.get_outputs()]
    maps = [enc.run(names, {"image": amfst_onnx.rgb_tensor(f, pad_multiple=8)}) for f in frames]
    feed = {**{f"src_{n}": m for n, m in zip(names, maps[0])}, **{f"dst_{n}": m for n, m in zip(names, maps[1])},
            "src_points": pts, "init_points": guess}
    return head.run(["dst_points"], feed)[0]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoder", type=Path, default=MODELS / "tiny_sparse_encoder.onnx")
    p.add_argument("--points", type=Path, default=MODELS / "tiny_sparse_points.onnx")
    p.add_argument("--out-encoder", type=Path, default=None, help="default: --encoder (in place)")
    p.add_argument("--out-points", type=Path, default=None, help="default: --points (in place)")
    args = p.parse_args()
    import onnx

    from amfst_cv.synth import SynthConfig, SyntheticClip

    old = (args.encoder.read_bytes(), args.points.read_bytes())
    docs = [onnx.load_from_string(data).doc_string for data in old]
    enc, head = load_pair(args.encoder, args.points)
    clip = SyntheticClip(SynthConfig.default(seed=3, n_frames=4, width_px=640, height_px=512, n_points=16))
    frames = list(clip.frames())[1:3]
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [639, 511], (1024, 2)).astype(np.float32)
    guess = (pts + rng.normal(0.0, 3.0, pts.shape)).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        enc_tmp, pts_tmp = Path(tmp) / "encoder.onnx", Path(tmp) / "points.onnx"
        export_sparse(enc, head, enc_tmp, pts_tmp, doc_encoder=docs[0], doc_points=docs[1])
        new = (enc_tmp.read_bytes(), pts_tmp.read_bytes())
    diff = float(np.abs(answers(*old, frames, pts, guess) - answers(*new, frames, pts, guess)).max())
    print(f"largest difference of the two pairs' answers, 1024 points: {diff:.2e} px")
    if diff > MAX_DIFF_PX:
        raise SystemExit(f"the re-exported pair differs by {diff} px > {MAX_DIFF_PX}: nothing written")
    for data, given, out in ((new[0], args.encoder, args.out_encoder), (new[1], args.points, args.out_points)):
        target = out or given
        tmp = target.with_suffix(".tmp.onnx")
        tmp.write_bytes(data)
        tmp.replace(target)
        print(f"wrote {target} ({len(data) / 1024:.0f} KiB, sha256 {hashlib.sha256(data).hexdigest()})")


if __name__ == "__main__":
    main()
