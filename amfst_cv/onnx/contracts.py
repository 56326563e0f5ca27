"""Model contracts: what each kind of model must look like, binding a session to one, dry runs."""
from __future__ import annotations

import dataclasses
import importlib
import logging
import importlib.util
from typing import Callable, Mapping, Sequence

import numpy as np
import onnxruntime as ort

from ..errors import InputError
from .sessions import _ORT_DTYPES

log = logging.getLogger(__name__)

__all__ = ["TensorSpec", "TensorInfo", "ModelContract", "ModelBinding", "describe_inputs", "describe_outputs",
           "format_tensors", "bind_model", "register_contract", "get_contract", "contract_kinds", "load_contracts",
           "CONTRACT_MODULES", "dry_inputs", "check_run_outputs", "DENSE_FLOW", "SPARSE_ENCODER", "SPARSE_POINTS"]

# --------------------------------------------------------------------------- contracts

Dim = int | str


@dataclasses.dataclass(frozen=True)
class TensorSpec:
    """What one input or output of a model must look like.

    Parameters
    ----------
    name : str
        Canonical name (the key in the binding).
    shape : tuple of (int or str)
        One entry per axis: an int is a fixed size, a str a symbolic size
        (``"H"``, ``"N"``) that must be consistent across the model's tensors.
        The rank is ``len(shape)``.
    dtype : str or tuple of str
        Accepted numpy dtype name(s) (``"float32"``, ``("float32", "int64")``).
    aliases : tuple of str
        Other names exporters use for the same tensor.
    optional : bool
        The model may lack it (the plug-in then does not feed or read it).
    fill : (float, float)
        Range of the uniform values :func:`dry_inputs` generates for it
        (integers are rounded), e.g. ``(0, 255)`` for an image.
    doc : str
        One-line meaning, shown by ``amfst model check``.
    """

    name: str
    shape: tuple[Dim, ...]
    dtype: str | tuple[str, ...] = "float32"
    aliases: tuple[str, ...] = ()
    optional: bool = False
    fill: tuple[float, float] = (0.0, 1.0)
    doc: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.dtype, str):
            object.__setattr__(self, "dtype", (self.dtype,))
        for d in self.shape:
            if isinstance(d, bool) or not isinstance(d, (int, str)):
                raise TypeError(f"TensorSpec {self.name}: dims must be int or str, got {d!r}")

    @property
    def rank(self) -> int:
        return len(self.shape)

    @property
    def names(self) -> tuple[str, ...]:
        return (self.name, *self.aliases)

    def describe(self) -> str:
        dims = ",".join(str(d) for d in self.shape)
        text = f"{self.name} [{dims}] {'|'.join(self.dtype)}"
        return text + (" (optional)" if self.optional else "")


@dataclasses.dataclass(frozen=True)
class TensorInfo:
    """An input or output as the session reports it: name, shape (int, or str/None if dynamic), dtype name."""

    name: str
    shape: tuple[int | str | None, ...]
    dtype: str

    def describe(self) -> str:
        dims = ",".join("?" if d is None else str(d) for d in self.shape)
        return f"{self.name} [{dims}] {self.dtype}"


@dataclasses.dataclass(frozen=True)
class ModelContract:
    """The inputs and outputs a kind of model must have.

    Parameters
    ----------
    kind : str
        Registry key (``"dense-flow"``).
    inputs, outputs : tuple of TensorSpec
        Required (and optional) tensors, bound by name or alias.
    description : str
        One paragraph for ``amfst model check``.
    extra_inputs : bool
        The model may have inputs the contract does not name (``check`` then
        decides if they are acceptable; :func:`dry_inputs` fills them).
    output_last : bool
        Bind the single output spec to the model's *last* output whatever its
        name (RAFT exports return a list of refinements ending with the final flow).
    min_outputs : int
        Fewest outputs the model must have.
    dry_dims : mapping str -> int
        Values of the symbolic dims for the dry inference of ``amfst model check``.
    check : callable, optional
        ``check(inputs, outputs) -> list of str`` extra problems, given the
        session's :class:`TensorInfo` tuples.
    """

    kind: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...] = ()
    description: str = ""
    extra_inputs: bool = False
    output_last: bool = False
    min_outputs: int = 1
    dry_dims: Mapping[str, int] = dataclasses.field(default_factory=dict)
    check: Callable[[tuple[TensorInfo, ...], tuple[TensorInfo, ...]], list[str]] | None = None

    def expected(self) -> str:
        text = "expected inputs " + ", ".join(s.describe() for s in self.inputs)
        if self.outputs:
            where = "last output " if self.output_last else "outputs "
            text += "; " + where + ", ".join(s.describe() for s in self.outputs)
        return text


@dataclasses.dataclass(frozen=True)
class ModelBinding:
    """How a session fits a contract.

    Attributes
    ----------
    inputs, outputs : dict str -> str
        Canonical name -> the session's name (optional tensors the model lacks are absent).
    dims : dict str -> int
        Symbolic dims the model's inputs fix (e.g. ``{"H": 440, "W": 1024}`` for a fixed-size model).
    """

    inputs: dict[str, str]
    outputs: dict[str, str]
    dims: dict[str, int]


def _dtype_name(ort_type: str) -> str:
    return _ORT_DTYPES.get(ort_type, ort_type)


def _info(args) -> tuple[TensorInfo, ...]:
    out = []
    for a in args:
        shape = tuple(d if isinstance(d, int) else (d or None) for d in (a.shape or ()))
        out.append(TensorInfo(a.name, shape, _dtype_name(a.type)))
    return tuple(out)


def describe_inputs(session: ort.InferenceSession) -> tuple[TensorInfo, ...]:
    """The session's inputs as :class:`TensorInfo`, in order."""
    return _info(session.get_inputs())


def describe_outputs(session: ort.InferenceSession) -> tuple[TensorInfo, ...]:
    """The session's outputs as :class:`TensorInfo`, in order."""
    return _info(session.get_outputs())


def format_tensors(infos: Sequence[TensorInfo]) -> str:
    """``"a [1,3,?,?] float32, b [N,2] float32"``."""
    return ", ".join(i.describe() for i in infos) or "none"


def _match(spec: TensorSpec, info: TensorInfo, role: str, dims: dict[str, int], where: dict[str, str],
           problems: list[str]) -> None:
    if len(info.shape) != spec.rank:
        problems.append(f"{role} {info.name} has rank {len(info.shape)}, expected {spec.rank} "
                        f"[{','.join(map(str, spec.shape))}]")
        return
    if info.dtype not in spec.dtype:
        problems.append(f"{role} {info.name} has dtype {info.dtype}, expected {' or '.join(spec.dtype)}")
    for axis, (want, got) in enumerate(zip(spec.shape, info.shape)):
        if not isinstance(got, int) or got < 0:
            continue  # dynamic in the model: anything goes
        if isinstance(want, int):
            if want != got:
                problems.append(f"{role} {info.name} has size {got} on axis {axis}, expected {want}")
        elif want in dims and dims[want] != got:
            problems.append(f"{role} {info.name} fixes {want}={got} but {where[want]} fixes {want}={dims[want]}")
        else:
            dims[want] = got
            where[want] = info.name


def _bind(specs: Sequence[TensorSpec], infos: Sequence[TensorInfo], role: str, dims: dict[str, int],
          where: dict[str, str], problems: list[str]) -> dict[str, str]:
    by_name = {i.name: i for i in infos}
    binding: dict[str, str] = {}
    for spec in specs:
        found = next((n for n in spec.names if n in by_name), None)
        if found is None:
            if not spec.optional:
                alias = f" (or {', '.join(spec.aliases)})" if spec.aliases else ""
                problems.append(f"no {role} named {spec.name}{alias}")
            continue
        _match(spec, by_name[found], role, dims, where, problems)
        binding[spec.name] = found
    return binding


def _raise(contract: ModelContract, problems: list[str], inputs, outputs, model_name: str | None) -> None:
    who = model_name or "the model"
    raise InputError(
        f"{who} does not fit the {contract.kind} contract: {contract.expected()}; "
        f"got inputs {format_tensors(inputs)}; outputs {format_tensors(outputs)}; "
        f"problems: {'; '.join(problems)}"
    )


def _bind_inputs(contract, inputs, dims, where, problems) -> dict[str, str]:
    binding = _bind(contract.inputs, inputs, "input", dims, where, problems)
    if not contract.extra_inputs:
        extra = [i.name for i in inputs if i.name not in binding.values()]
        if extra:
            problems.append(f"unexpected input(s) {', '.join(extra)} (the {contract.kind} plug-in feeds only "
                            f"{', '.join(s.name for s in contract.inputs)})")
    return binding


def _bind_outputs(contract, outputs, dims, where, problems) -> dict[str, str]:
    if len(outputs) < contract.min_outputs:
        problems.append(f"the model has {len(outputs)} output(s), expected at least {contract.min_outputs}")
        return {}
    if contract.output_last and contract.outputs:
        assert len(contract.outputs) == 1, "output_last binds exactly one output spec"
        spec = contract.outputs[0]
        last = outputs[-1]
        _match(spec, last, "output", dims, where, problems)
        return {spec.name: last.name}
    return _bind(contract.outputs, outputs, "output", dims, where, problems)


def bind_model(session: ort.InferenceSession, contract: ModelContract, *, model_name: str | None = None
               ) -> ModelBinding:
    """Check a session against a contract and bind its inputs and outputs.

    Returns
    -------
    ModelBinding

    Raises
    ------
    InputError
        One line naming what was expected, what the model has, and every problem found.
    """
    if not isinstance(contract, ModelContract):
        raise TypeError(f"contract must be a ModelContract, got {type(contract).__name__}")
    inputs, outputs = describe_inputs(session), describe_outputs(session)
    problems: list[str] = []
    dims: dict[str, int] = {}
    where: dict[str, str] = {}
    bound_in = _bind_inputs(contract, inputs, dims, where, problems)
    # Outputs are checked against the sizes the inputs fix, but sizes only an output fixes
    # (shape inference sometimes makes them static) do not constrain what is fed.
    bound_out = _bind_outputs(contract, outputs, dict(dims), dict(where), problems)
    if contract.check is not None and not problems:
        problems.extend(contract.check(inputs, outputs))
    if problems:
        _raise(contract, problems, inputs, outputs, model_name)
    return ModelBinding(bound_in, bound_out, dims)


# --------------------------------------------------------------------------- registry

_CONTRACTS: dict[str, ModelContract] = {}

#: Modules that register contracts when imported (``load_contracts`` imports those that exist).
CONTRACT_MODULES: tuple[str, ...] = ("amfst_cv.stereo.onnx_disparity", "amfst_cv.segmentation.sam2_onnx")


def register_contract(contract: ModelContract) -> ModelContract:
    """Add a contract to the registry under ``contract.kind`` (re-registering the same object is a no-op)."""
    if not isinstance(contract, ModelContract):
        raise TypeError(f"contract must be a ModelContract, got {type(contract).__name__}")
    old = _CONTRACTS.get(contract.kind)
    if old is not None and old is not contract:
        raise ValueError(f"model contract {contract.kind!r} is already registered")
    _CONTRACTS[contract.kind] = contract
    return contract


def load_contracts() -> None:
    """Import the modules listed in :data:`CONTRACT_MODULES` so their contracts are registered."""
    for name in CONTRACT_MODULES:
        if importlib.util.find_spec(name) is None:
            log.debug("contract module %s is not part of this installation", name)
            continue
        importlib.import_module(name)


def contract_kinds() -> tuple[str, ...]:
    """Registered contract kinds, sorted (after :func:`load_contracts`)."""
    load_contracts()
    return tuple(sorted(_CONTRACTS))


def get_contract(kind: str) -> ModelContract:
    """The contract registered as ``kind``.

    Raises
    ------
    InputError
        Unknown kind (the message lists the known ones).
    """
    if kind not in _CONTRACTS:
        load_contracts()
    try:
        return _CONTRACTS[kind]
    except KeyError:
        raise InputError(f"unknown model kind {kind!r}; choose one of {', '.join(sorted(_CONTRACTS))}") from None


# --------------------------------------------------------------------------- dry runs

#: Size used for a dynamic dim that neither the model nor the contract's ``dry_dims`` fixes.
DRY_DIM_DEFAULT = 8


def dry_inputs(session: ort.InferenceSession, contract: ModelContract, binding: ModelBinding, *,
               seed: int = 0) -> dict[str, np.ndarray]:
    """Generate one random feed for every session input (for ``amfst model check``).

    Sizes: the model's own fixed sizes, else the contract's ``dry_dims`` for the
    symbolic dim at that axis, else :data:`DRY_DIM_DEFAULT`. Values are uniform
    in the spec's ``fill`` range (``(0, 1)`` for inputs the contract does not name).

    Returns
    -------
    dict str -> numpy.ndarray
        Session input name -> array of the input's dtype.
    """
    rng = np.random.default_rng(seed)
    spec_of = {binding.inputs[s.name]: s for s in contract.inputs if s.name in binding.inputs}
    feed = {}
    for info in describe_inputs(session):
        spec = spec_of.get(info.name)
        shape = []
        for axis, got in enumerate(info.shape):
            if isinstance(got, int) and got >= 0:
                shape.append(got)
                continue
            want = spec.shape[axis] if spec is not None else None
            if isinstance(want, int):
                shape.append(want)
            elif isinstance(want, str):
                shape.append(binding.dims.get(want, contract.dry_dims.get(want, DRY_DIM_DEFAULT)))
            else:
                shape.append(DRY_DIM_DEFAULT)
        low, high = spec.fill if spec is not None else (0.0, 1.0)
        values = rng.uniform(low, high, size=shape)
        dtype = np.dtype(info.dtype)
        if dtype.kind in "iub":
            values = np.rint(values)
        feed[info.name] = values.astype(dtype)
    return feed


def check_run_outputs(contract: ModelContract, binding: ModelBinding, feed: Mapping[str, np.ndarray],
                      outputs: Mapping[str, np.ndarray], *, model_name: str | None = None) -> None:
    """Check the arrays a run returned against the contract's output shapes.

    The symbolic dims take the values the feed gave them (``H`` = the fed
    image height, ...), so a flow model that returns ``[1,2,H/8,W/8]`` where
    ``[1,2,H,W]`` is due is caught.

    Parameters
    ----------
    feed : mapping str -> numpy.ndarray
        Session input name -> fed array.
    outputs : mapping str -> numpy.ndarray
        Session output name -> returned array.

    Raises
    ------
    InputError
        An output's shape does not fit.
    """
    dims: dict[str, int] = {}
    for spec in contract.inputs:
        arr = feed.get(binding.inputs.get(spec.name, ""))
        if arr is None:
            continue
        for want, got in zip(spec.shape, arr.shape):
            if isinstance(want, str):
                dims.setdefault(want, int(got))
    problems = []
    for spec in contract.outputs:
        name = binding.outputs.get(spec.name)
        if name is None or name not in outputs:
            continue
        got = tuple(np.shape(outputs[name]))
        want = tuple(d if isinstance(d, int) else dims.get(d) for d in spec.shape)
        if len(got) != len(want) or any(w is not None and w != g for w, g in zip(want, got)):
            text = ",".join("?" if w is None else str(w) for w in want)
            problems.append(f"output {name} has shape {list(got)}, expected [{text}]")
    if problems:
        who = model_name or "the model"
        raise InputError(f"{who} does not fit the {contract.kind} contract at run time: {'; '.join(problems)}")


# --------------------------------------------------------------------------- the flow contracts

DENSE_FLOW = register_contract(ModelContract(
    kind="dense-flow",
    inputs=(
        # "0" / "1": PINTO's RAFT exports, as OpenCV Zoo's raft.py feeds them
        TensorSpec("image1", (1, 3, "H", "W"), "float32", aliases=("img1", "image_1", "input1", "frame1", "0"),
                   fill=(0.0, 255.0), doc="source frame, RGB 0-255, H and W multiples of 8"),
        TensorSpec("image2", (1, 3, "H", "W"), "float32", aliases=("img2", "image_2", "input2", "frame2", "1"),
                   fill=(0.0, 255.0), doc="destination frame, RGB 0-255"),
    ),
    outputs=(TensorSpec("flow", (1, 2, "H", "W"), "float32", doc="flow (u, v) in model-input pixels"),),
    output_last=True,
    description="RAFT-style dense flow: two RGB 0-255 images [1,3,H,W] (H, W multiples of 8) -> "
                "flow [1,2,H,W] (u, v), or a list of outputs ending with it",
    dry_dims={"H": 64, "W": 96},
))


def _check_sparse_points(inputs: tuple[TensorInfo, ...], outputs: tuple[TensorInfo, ...]) -> list[str]:
    """Every feature input comes as a ``src_<name>`` / ``dst_<name>`` pair."""
    names = {i.name for i in inputs} - {"src_points", "init_points"}
    problems = []
    odd = sorted(n for n in names if not (n.startswith("src_") or n.startswith("dst_")))
    if odd:
        problems.append(f"input(s) {', '.join(odd)} are neither src_<feature> nor dst_<feature>")
    src = {n[4:] for n in names if n.startswith("src_")}
    dst = {n[4:] for n in names if n.startswith("dst_")}
    for f in sorted(src ^ dst):
        have, lack = ("src", "dst") if f in src else ("dst", "src")
        problems.append(f"feature {f} has a {have}_{f} input but no {lack}_{f} input")
    if not src & dst:
        problems.append("no src_<feature>/dst_<feature> input pair")
    return problems


SPARSE_ENCODER = register_contract(ModelContract(
    kind="sparse-encoder",
    inputs=(TensorSpec("image", (1, 3, "H", "W"), "float32", aliases=("input", "img"), fill=(0.0, 255.0),
                       doc="frame, RGB 0-255, H and W padded to the model's multiple"),),
    outputs=(),
    min_outputs=1,
    description="SENDD-like encoder: image [1,3,H,W] RGB 0-255 -> one or more feature maps "
                "(any names; each is fed to the point graph as src_<name> and dst_<name>)",
    dry_dims={"H": 64, "W": 96},
))

SPARSE_POINTS = register_contract(ModelContract(
    kind="sparse-points",
    inputs=(TensorSpec("src_points", ("N", 2), "float32", fill=(0.0, 60.0),
                       doc="points (x, y) in the source frame, pixels"),
            TensorSpec("init_points", ("N", 2), "float32", fill=(0.0, 60.0), optional=True,
                       doc="initial guesses (x, y) in the destination frame, pixels"),),
    outputs=(
        TensorSpec("dst_points", ("N", 2), "float32", doc="points (x, y) in the destination frame, pixels"),
        TensorSpec("confidence", ("N",), "float32", optional=True, doc="per-point confidence in [0, 1]"),
    ),
    extra_inputs=True,
    description="SENDD-like point graph: src_<f>, dst_<f> for every encoder output f, "
                "src_points [N,2] (+ optional init_points [N,2]) -> dst_points [N,2] (+ optional confidence [N])",
    dry_dims={"N": 16},
    check=_check_sparse_points,
))
