"""Shared pieces of the training tools: seeding, resumable checkpoints, ONNX export, argument parsing.

Reproducibility: every random draw of step ``k`` comes from
``numpy.random.default_rng([seed, k])`` and torch's generator is seeded once,
so a run's batches depend on ``(seed, step)`` only. With the same thread
count, a resumed run equals an uninterrupted one, and two runs with the same
seed give the same weights (``python tools/train/check_repro.py`` checks it).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import random
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

try:
    import torch
except ImportError as exc:  # the tools need the train extra; the package never does
    raise SystemExit("the training tools need torch: pip install -e '.[train]' "
                     "(torch==2.13.0, the CPU build on this machine)") from exc


def base_parser(description: str, *, steps: int, out: str, export: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data",
                   help="the shared data folder (textures; the evaluation pairs are never trained on)")
    p.add_argument("--out", type=Path, default=REPO / "tools" / "train" / "runs" / out,
                   help="run folder: checkpoint and log")
    p.add_argument("--export", type=Path, default=REPO / "amfst_cv" / "models" / export,
                   help="where the ONNX file goes at the end")
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (fixed, for reproducibility)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--checkpoint-every", type=int, default=200)
    p.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint in --out")
    p.add_argument("--stop-at", type=int, default=None,
                   help="stop after this step with a checkpoint, as an interrupted run would (no export)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def seed_everything(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)


def step_rng(seed: int, step: int) -> np.random.Generator:
    return np.random.default_rng([seed, step])


def lr_at(step: int, steps: int, lr: float) -> float:
    """Linear warm-up over 2 % of the run, then cosine decay to 5 %."""
    warm = max(1, steps // 50)
    if step < warm:
        return float(lr * (step + 1) / warm)
    t = (step - warm) / max(1, steps - warm)
    return float(lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * t))))


def save_checkpoint(path: Path, modules: dict, optimizer, step: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"step": step, "optimizer": optimizer.state_dict(),
                **{k: m.state_dict() for k, m in modules.items()}}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, modules: dict, optimizer) -> int:
    state = torch.load(path, map_location="cpu", weights_only=True)
    for k, m in modules.items():
        m.load_state_dict(state[k])
    optimizer.load_state_dict(state["optimizer"])
    return int(state["step"])


class Call(torch.nn.Module):
    """Wraps a module so the exporter calls it with positional arguments only."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *args):
        return self.net(*args)


def export_onnx(net: torch.nn.Module, args: tuple, path: Path, *, input_names, output_names, dynamic_axes,
                doc: str) -> str:
    """Export with the TorchScript exporter (opset 17), atomically; returns the file's SHA-256."""
    import onnx

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.onnx")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(Call(net).eval(), args, str(tmp), dynamo=False, opset_version=17,
                          input_names=list(input_names), output_names=list(output_names),
                          dynamic_axes=dynamic_axes, do_constant_folding=True)
    model = onnx.load(str(tmp))
    model.doc_string = doc
    model.producer_name = "amfst_cv tools/train"
    onnx.checker.check_model(model)
    onnx.save(model, str(tmp))
    os.replace(tmp, path)
    return hashlib.sha256(path.read_bytes()).hexdigest()
