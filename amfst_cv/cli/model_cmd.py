"""``amfst model check FILE [--kind KIND]``: does a model file fit a plug-in contract?

Prints the model's inputs and outputs (names, shapes, dtypes as onnxruntime
reports them), binds them to the contract of ``KIND`` (SPEC 4.8; without
``--kind``, every registered contract is tried), runs one inference on a
generated input and reports its latency. Exit 2 when the model does not fit.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import onnxruntime as ort

from .. import onnx as _onnx
from ..errors import InputError

__all__ = ["add_parser", "run"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> None:
    parser = subparsers.add_parser("model", parents=[common], help="inspect learned plug-in model files (ONNX)",
                                   description="Inspect learned plug-in model files (ONNX).")
    sub = parser.add_subparsers(dest="model_command", metavar="ACTION")
    sub.required = True
    check = sub.add_parser("check", parents=[common], help="check a model file against a plug-in contract",
                           description=__doc__.splitlines()[0])
    check.add_argument("file", type=Path, metavar="FILE", help="the .onnx model file")
    check.add_argument("--kind", default=None,
                       help="contract kind: dense-flow, sparse-encoder, sparse-points, stereo, sam2-encoder, "
                            "sam2-decoder (default: try every registered kind)")
    check.add_argument("--providers", default=",".join(_onnx.SessionConfig().providers),
                       help="comma-separated execution providers, full or short names (default: %(default)s)")
    check.add_argument("--threads", type=int, default=0, help="intra-op threads (0 = onnxruntime's choice)")
    check.add_argument("--optimization", default=_onnx.SessionConfig().graph_optimization,
                       choices=tuple(_onnx.GRAPH_OPTIMIZATION_LEVELS), help="graph optimisation level (default: %(default)s)")
    check.add_argument("--encoder-model", type=Path, default=None, metavar="FILE",
                       help="sparse-points only: feed the point graph the features this sparse-encoder "
                            "computes on two generated frames instead of random arrays")
    check.add_argument("--seed", type=int, default=0, help="seed of the generated dry-run input")
    check.set_defaults(run=run)


def _session_config(args) -> _onnx.SessionConfig:
    try:
        return _onnx.SessionConfig(providers=args.providers, intra_op_threads=args.threads,
                                   graph_optimization=args.optimization)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def _table(infos) -> list[str]:
    if not infos:
        return ["  (none)"]
    width = max(len(i.name) for i in infos)
    return [f"  {i.name:<{width}}  [{','.join('?' if d is None else str(d) for d in i.shape)}]  {i.dtype}"
            for i in infos]


def run(args) -> int:
    """Check ``args.file``; returns 0 when it fits (raises InputError, exit 2, when not)."""
    config = _session_config(args)
    session = _onnx.make_session(args.file, config)
    name = args.file.name
    inputs, outputs = _onnx.describe_inputs(session), _onnx.describe_outputs(session)
    print(f"model {args.file} (onnxruntime {ort.__version__}, providers {', '.join(session.get_providers())})")
    print("inputs:")
    print("\n".join(_table(inputs)))
    print("outputs:")
    print("\n".join(_table(outputs)))

    if args.kind is not None:
        contract = _onnx.get_contract(args.kind)
        binding = _onnx.bind_model(session, contract, model_name=name)
    else:
        fits, misfits = [], []
        for kind in _onnx.contract_kinds():
            candidate = _onnx.get_contract(kind)
            try:
                fits.append((candidate, _onnx.bind_model(session, candidate, model_name=name)))
            except InputError as exc:
                misfits.append(f"{kind}: {str(exc).rsplit('problems: ', 1)[-1]}")
        if not fits:
            raise InputError(f"{name} fits none of the plug-in contracts ({'; '.join(misfits)})")
        print(f"fits the contract(s) {', '.join(c.kind for c, _ in fits)}; checking {fits[0][0].kind}")
        contract, binding = fits[0]

    print(f"contract {contract.kind}: {contract.description}")
    for spec in contract.inputs:
        bound = binding.inputs.get(spec.name)
        print(f"  input  {spec.describe():<40} <- {bound if bound else '(absent, optional)'}")
    if contract.extra_inputs:
        named = set(binding.inputs.values())
        for info in inputs:
            if info.name not in named:
                print(f"  input  {info.describe():<40} (fed by the plug-in)")
    for spec in contract.outputs:
        bound = binding.outputs.get(spec.name)
        where = " (last output)" if contract.output_last else ""
        print(f"  output {spec.describe():<40} <- {bound + where if bound else '(absent, optional)'}")
    if binding.dims:
        print("  fixed sizes: " + ", ".join(f"{k}={v}" for k, v in sorted(binding.dims.items())))
    print(f"fits the {contract.kind} contract")

    feed = _onnx.dry_inputs(session, contract, binding, seed=args.seed)
    if args.encoder_model is not None:
        if contract.kind != "sparse-points":
            raise InputError(f"--encoder-model only applies to the sparse-points kind, not {contract.kind}")
        feed.update(_encoder_features(args.encoder_model, config, session, seed=args.seed))
    fed = ", ".join(f"{k} [{','.join(map(str, v.shape))}] {v.dtype}" for k, v in feed.items())
    try:
        results, latency_ms = _onnx.run_timed(session, feed)
    except _onnx.RUN_ERRORS as exc:
        raise InputError(f"{name}: the dry run failed on the generated input ({fed}): "
                         f"{' '.join(str(exc).split())}") from exc
    by_name = dict(zip((o.name for o in outputs), results))
    got = ", ".join(f"{k} [{','.join(map(str, v.shape))}] {v.dtype}" for k, v in by_name.items())
    print(f"dry run: fed {fed}")
    print(f"dry run: got {got}")
    _onnx.check_run_outputs(contract, binding, feed, by_name, model_name=name)
    print(f"dry run latency: {latency_ms:.1f} ms (one inference, first run, "
          f"{', '.join(session.get_providers())})")
    return 0


def _encoder_features(path: Path, config: _onnx.SessionConfig, points_session, *, seed: int) -> dict:
    """``src_<f>`` / ``dst_<f>`` feeds: the encoder's outputs on two generated frames."""
    encoder = _onnx.make_session(path, config)
    binding = _onnx.bind_model(encoder, _onnx.SPARSE_ENCODER, model_name=path.name)
    names = [o.name for o in encoder.get_outputs()]
    wanted = {i.name for i in points_session.get_inputs()} - {"src_points", "init_points"}
    given = {f"{side}_{n}" for n in names for side in ("src", "dst")}
    if given != wanted:
        raise InputError(f"encoder {path.name} outputs {', '.join(names)}, so the point graph needs inputs "
                         f"{', '.join(sorted(given))}; it has {', '.join(sorted(wanted))}")
    feed = {}
    for side, offset in (("src", 0), ("dst", 1)):
        maps = encoder.run(names, _onnx.dry_inputs(encoder, _onnx.SPARSE_ENCODER, binding, seed=seed + offset))
        feed.update({f"{side}_{n}": m for n, m in zip(names, maps)})
    return feed
