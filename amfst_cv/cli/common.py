"""Helpers shared by the ``amfst`` sub-commands.

Configuration files
    :func:`load_config_file` reads a TOML (``tomllib``, or ``tomli`` before
    Python 3.11) or JSON file into a plain mapping. :func:`resolve_options`
    merges it with the command line: a flag given on the command line wins over
    the file, the file wins over the built-in default, and a key that is not an
    option (nor an allowed table) is an :class:`~amfst_cv.errors.InputError`,
    so a typo never silently falls back to a default. To make "given on the
    command line" detectable, config-file-able options are declared with
    ``default=None`` and their real defaults live in an :class:`Option` table.

Progress
    :func:`progress` wraps an iterable in a ``tqdm`` bar counting frames (its
    rate reads frames/s), written to stderr and disabled by ``-q``.

Output folders
    :func:`check_out_dir` validates an output folder *before* anything is written
    (not a file, creatable, writable); :class:`~amfst_cv.io.run_folder.RunFolder`
    (every command writes through it) refuses inputs
    inside the folder and a folder another run holds, stages the run's files and
    commits them as one set that replaces the earlier run's (and nothing else).
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from ..errors import InputError
from ..io.run_folder import RunFolder, check_folder

__all__ = ["Option", "load_config_file", "resolve_options", "progress", "check_out_dir", "RunFolder",
           "fold_model_flags", "flags_for_fields", "backend_fields", "SAM2_MODEL_FIELDS",
           "DISPARITY_MODEL_FIELDS", "names_help", "build_from_flags"]

if sys.version_info >= (3, 11):
    import tomllib as _toml
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as _toml


@dataclasses.dataclass(frozen=True)
class Option:
    """A setting that can come from the command line or from a ``--config`` file.

    Attributes
    ----------
    default : object
        Value when neither the command line nor the file gives one.
    convert : callable
        Applied to a value read from the file (the command line's values are
        converted by argparse); raises ``ValueError``/``TypeError`` on bad values.
    """

    default: Any
    convert: Callable[[Any], Any] = lambda value: value


def load_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``.toml`` or ``.json`` configuration file into a mapping.

    Raises
    ------
    InputError
        Missing file, unknown suffix, syntax error, or a top level that is not a table.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"config file {p} is a folder, not a file (.toml or .json)")
    if not p.is_file():
        raise InputError(f"config file {p} does not exist")
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            with open(p, "rb") as fh:
                values = _toml.load(fh)
        elif suffix == ".json":
            values = json.loads(p.read_text(encoding="utf-8"))
        else:
            raise InputError(f"config file {p}: unknown suffix {p.suffix!r}; use .toml or .json")
    except (_toml.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"config file {p} is not valid {suffix[1:].upper()}: {' '.join(str(exc).split())}") from None
    if not isinstance(values, dict):
        raise InputError(f"config file {p}: the top level must be a table of settings")
    return values


def resolve_options(args, options: Mapping[str, Option], file_values: Mapping[str, Any] | None = None, *,
                    tables: Iterable[str] = (), source: str = "config file") -> dict[str, Any]:
    """Merge command-line values over a config file over defaults.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed command line; an option counts as given when its attribute is not None.
    options : mapping of str to Option
        Settings by name (the argparse ``dest``, e.g. ``tau_px``).
    file_values : mapping, optional
        Contents of the config file.
    tables : iterable of str
        Extra keys the file may hold (sub-tables such as ``flow_config``), passed
        through as mappings.
    source : str
        Name of the file, for error messages.

    Returns
    -------
    dict
        Every option's value, plus the tables present in the file.

    Raises
    ------
    InputError
        Unknown key in the file, a table that is not a table, or a bad value.
    """
    file_values = dict(file_values or {})
    tables = tuple(tables)
    unknown = sorted(set(file_values) - set(options) - set(tables))
    if unknown:
        known = ", ".join(sorted(set(options) | set(tables)))
        raise InputError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; known keys are {known}")
    resolved: dict[str, Any] = {}
    for name, option in options.items():
        from_file = option.default
        if name in file_values:
            # checked even where a flag overrides it: a wrong file should not pass unnoticed
            try:
                from_file = option.convert(file_values[name])
            except (TypeError, ValueError) as exc:
                raise InputError(f"{source}: bad value for {name!r}: {' '.join(str(exc).split())}") from None
        given = getattr(args, name, None)
        resolved[name] = given if given is not None else from_file
    for name in tables:
        if name in file_values:
            if not isinstance(file_values[name], dict):
                raise InputError(f"{source}: {name!r} must be a table (TOML [{name}] / a JSON object)")
            resolved[name] = dict(file_values[name])
    return resolved


def progress(iterable: Iterable, *, total: int | None = None, desc: str = "", quiet: bool = False,
             unit: str = "frame"):
    """A tqdm progress bar over ``iterable`` on stderr; rates read ``unit``/s.

    Disabled with ``quiet`` and whenever stderr is not a terminal (a log file or a pipe would fill
    with ``\\r`` redraws).
    """
    from tqdm import tqdm

    disable = quiet or not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True, file=sys.stderr,
                leave=False)


def check_out_dir(path: str | os.PathLike) -> Path:
    """Validate an output folder without creating anything (:func:`amfst_cv.io.run_folder.check_folder`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InputError
        The path or an ancestor is a file, or the folder cannot be written.
    """
    return check_folder(path)


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """Validate an output file before any work: its folder exists and is writable, it is not a folder.

    Raises
    ------
    InputError
        Naming ``flag``: an empty path, a missing or unwritable folder, a folder in the file's place,
        or an existing file that cannot be replaced.
    """
    if not str(path).strip():
        raise InputError(f"{flag} is empty: give a file name")
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise InputError(f"{flag} {p} is a folder, not a file")
    if not folder.is_dir():
        raise InputError(f"{flag}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: folder {folder} is not writable")
    return p



#: Model-file flags (argparse destinations) and the config fields they fill: the SAM2 segmenter
#: (:class:`~amfst_cv.segmentation.sam2_onnx.SAM2Config`) and an ONNX disparity backend.
SAM2_MODEL_FIELDS = {"sam2_encoder": "encoder_path", "sam2_decoder": "decoder_path"}
DISPARITY_MODEL_FIELDS = {"disparity_model": "model_path"}


def fold_model_flags(values: Mapping[str, Any], fields: Iterable[str], opts: Mapping[str, Any],
                     model_flags: Mapping[str, str], what: str) -> dict:
    """Fold model-file flags (dest -> config field) and --providers/--threads into a config mapping.

    Model flags must name existing files and fit ``fields``; ``--providers``/``--threads``
    go into the ``session`` table when the component has one (``opts`` without those keys
    folds none). The result goes to a stage factory (``build_flow``, ``build_segmenter``,
    ``build_disparity``).
    """
    values = dict(values)
    for dest, field in model_flags.items():
        if opts[dest] is None:
            continue
        if field not in fields:
            raise InputError(f"--{dest.replace('_', '-')} does not apply to {what}")
        if not Path(opts[dest]).is_file():
            raise InputError(f"model file {opts[dest]} does not exist")
        values[field] = opts[dest]
    providers, threads = opts.get("providers"), opts.get("threads")
    if "session" in fields and (providers is not None or threads is not None):
        session = dict(values.get("session") or {})
        if providers is not None:
            session["providers"] = providers
        if threads is not None:
            session["intra_op_threads"] = threads
        values["session"] = session
    return values


def flags_for_fields(message: str, fields: dict[str, str]) -> str:
    """Rewrite a library message so that it names command-line flags, not configuration fields.

    ``fields`` maps flag destinations to config fields (``{"encoder_model": "encoder_path"}``);
    ``"give encoder_path (or config.encoder_path)"`` becomes ``"give --encoder-model"``. A
    configuration table's list of known keys (``"...; known keys are ..."``) keeps the keys.
    """
    message = " ".join(message.split())
    head, sep, keys = message.partition("known keys are")
    for dest, field in fields.items():
        flag = "--" + dest.replace("_", "-")
        head = re.sub(rf"\s*\(or config\.{field}\)", "", head)
        head = re.sub(rf"\b(config\.)?{field}\b", flag, head)
    return head + sep + keys


def backend_fields(cls) -> tuple[str, ...]:
    """The configuration fields a backend class takes (none without a config class)."""
    from .._registry import config_class_of

    config_cls = config_class_of(cls)
    return config_cls.field_names() if config_cls is not None else ()


def names_help(registry, default: str | None, *, notes: Mapping[str, str] | None = None) -> str:
    """A registry's names for a help string, the default first: ``"lk (default), dis, onnx-dense"``.

    Read from the registry when the parser is built, so the help lists what is installed
    (entry points included) and cannot drift from the default. ``notes`` adds a word per name.
    """
    notes = dict(notes or {})
    names = sorted(registry.names(), key=lambda n: (n != default, n))
    return ", ".join(n + (f" ({'default' + (', ' + notes[n] if n in notes else '')})" if n == default
                          else (f" ({notes[n]})" if n in notes else "")) for n in names)


def build_from_flags(factory: Callable, registry, name: str, table: Mapping[str, Any] | None,
                     opts: Mapping[str, Any], model_fields: Mapping[str, str], *, flag: str):
    """The backend ``name`` from its config ``table`` with the model flags folded in, by the stage's factory.

    ``factory`` is the library's one factory of the kind (``build_flow``, ``build_disparity``,
    ``build_segmenter``) and ``registry`` its registry. Errors are one-line :class:`InputError`s that
    name the command-line flags (``--disparity-model``), not the config fields behind them.
    """
    if name not in registry:
        raise InputError(f"unknown {registry.kind} {name!r}; choose one of {', '.join(registry.names())}")
    values = fold_model_flags(table or {}, backend_fields(registry.get(name)), opts, model_fields, f"{flag} {name}")
    try:
        return factory(name, values, flag=flag)
    except InputError as exc:  # name the flags, not the config fields
        raise InputError(flags_for_fields(str(exc), model_fields)) from None
