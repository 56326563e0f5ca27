"""Train each model twice with the same seed for a few steps and compare the results.

Prints, per model, the SHA-256 of both ONNX exports and the largest absolute difference between the
two runs' weights; exits 1 when the weights differ by more than ``--tolerance``. A run interrupted
and resumed from its checkpoint is compared too (``--resume-at``): it must give the same weights.

    python tools/train/check_repro.py --steps 60
"""
from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
SCRIPTS = {"stereo": ("train_stereo.py", ("net",), "tiny_stereo.onnx"),
           "sparse": ("train_sparse.py", ("encoder", "points"), "tiny_sparse_encoder.onnx")}


def train(script: str, out: Path, steps: int, seed: int, *, fresh: bool = True, stop_at: int | None = None) -> None:
    cmd = [sys.executable, str(HERE / script), "--steps", str(steps), "--seed", str(seed), "--out", str(out),
           "--export", str(out / "model.onnx"), "--checkpoint-every", "10", "-q"] + (["--fresh"] if fresh else [])
    if stop_at is not None:
        cmd += ["--stop-at", str(stop_at)]
    subprocess.run(cmd, check=True, capture_output=True)


def weights(out: Path, keys) -> dict[str, torch.Tensor]:
    state = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    return {f"{k}.{name}": v for k in keys for name, v in state[k].items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume-at", type=int, default=30, help="the third run stops here and resumes")
    p.add_argument("--tolerance", type=float, default=1e-6)
    p.add_argument("--models", nargs="+", default=list(SCRIPTS), choices=list(SCRIPTS))
    args = p.parse_args(argv)
    ok = True
    print("| model | run | ONNX SHA-256 | max abs weight difference to run A |")
    print("|---|---|---|---|")
    for model in args.models:
        script, keys, _ = SCRIPTS[model]
        with tempfile.TemporaryDirectory() as tmp:
            a, b, c = (Path(tmp) / n for n in "abc")
            train(script, a, args.steps, args.seed)
            train(script, b, args.steps, args.seed)
            train(script, c, args.steps, args.seed, stop_at=args.resume_at)  # interrupted ...
            train(script, c, args.steps, args.seed, fresh=False)  # ... and resumed
            wa = weights(a, keys)
            for name, run in (("A", a), ("B (same seed)", b), ("C (stopped and resumed)", c)):
                wr = weights(run, keys)
                diff = max(float((wa[k] - wr[k]).abs().max()) for k in wa)
                sha = hashlib.sha256((run / "model.onnx").read_bytes()).hexdigest()[:16]
                print(f"| {model} | {name} | {sha} | {diff:.2e} |")
                ok &= diff <= args.tolerance
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
