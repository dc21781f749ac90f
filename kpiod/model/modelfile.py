"""The model file: one `.npz` holding a KoopmanModel, its provenance and any designed extras.

Layout (a zip of `.npy` members, readable by `numpy.load`):
- `A_v`, `B_v`, `c_v`: the model's arrays;
- `extra/<name>`: caller arrays, e.g. designed chain gains under "kpio/n10/K";
- `meta`: UTF-8 JSON as a uint8 array: format and version, kpiod version, dt_s, input
  convention, training delay, observables (centres, widths, z-scoring), the model's metadata
  (ridge, training data hash and sample count, validation figures — filled by the fit), the
  caller's extra meta, and an integrity digest: sha256 over every array's name, dtype, shape and
  bytes plus the canonical JSON of the meta without the digest.

Writing is deterministic (sorted members, stored uncompressed, fixed timestamps) and atomic (a
temporary file renamed into place). Loading refuses, with `ModelFileError` naming the path and
the fault, a file that is truncated, edited, of another format version, or whose Δt (or input
convention, or training delay) differs from what the caller expects.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import kpiod
from kpiod.model.koopman import KoopmanModel
from kpiod.model.observables import Observables

FORMAT = "kpiod-model"
FORMAT_VERSION = 1
META = "meta"
EXTRA_PREFIX = "extra/"
DT_TOLERANCE_S = 1e-9
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_NAME = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")


class ModelFileError(Exception):
    """A model file that cannot be used; the message names the path and the fault."""


@dataclass(frozen=True)
class ModelFile:
    """What `load_model` returns: the model, the caller's extras, and the whole decoded meta."""

    model: KoopmanModel
    extra_arrays: dict[str, np.ndarray]
    extra_meta: dict
    meta: dict


def save_model(
    path: str | os.PathLike,
    model: KoopmanModel,
    extra_arrays: dict[str, np.ndarray] | None = None,
    extra_meta: dict | None = None,
) -> None:
    """Write `model` (+ extras) to path; same inputs give the same bytes."""
    path = Path(path)
    arrays = {"A_v": model.A_v, "B_v": model.B_v, "c_v": model.c_v}
    for name, value in (extra_arrays or {}).items():
        if not _valid_name(name):
            raise ValueError(
                f"extra array name {name!r}: use '/'-separated parts of letters, digits, _ . -"
            )
        value = np.asarray(value)
        if value.dtype.hasobject:
            raise ValueError(f"extra array {name!r} has dtype object; store numbers only")
        arrays[EXTRA_PREFIX + name] = value
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kpiod_version": kpiod.__version__,
        "dt_s": model.dt_s,
        "input_convention": model.input_convention,
        "training_delay_s": model.training_delay_s,
        "observables": model.observables.to_meta(),
        "metadata": model.metadata,
        "extra_meta": extra_meta or {},
    }
    try:
        meta = json.loads(json.dumps(meta))  # normalise (tuples → lists) before hashing
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model metadata or extra_meta is not JSON-serialisable: {exc}") from exc
    meta["digest"] = _digest(arrays, meta)
    members = {name: np.ascontiguousarray(a) for name, a in arrays.items()}
    members[META] = np.frombuffer(_canonical(meta), dtype=np.uint8)

    tmp = path.with_name(path.name + ".tmp")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
            for name in sorted(members):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, members[name], allow_pickle=False)
                info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
                info.create_system = 3
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_model(
    path: str | os.PathLike,
    dt_s: float | None = None,
    *,
    input_convention: str | None = None,
    training_delay_s: float | None = None,
) -> ModelFile:
    """Read and verify a model file; refuse it (ModelFileError) if anything is wrong.

    dt_s, input_convention, training_delay_s: what the caller runs with; a model that differs
    (Δt or delay by more than 1e-9 s) is refused with both values in the message.
    """
    path = Path(path)
    arrays = _read_members(path)
    if META not in arrays:
        raise ModelFileError(f"{path}: no '{META}' entry: not a kpiod model file")
    try:
        meta = json.loads(arrays.pop(META).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(f"{path}: the meta entry is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a kpiod model file (format {_get(meta, 'format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: model file format version {meta.get('format_version')!r}; "
            f"this kpiod ({kpiod.__version__}) reads version {FORMAT_VERSION}"
        )
    stored = meta.pop("digest", None)
    if stored != _digest(arrays, meta):
        raise ModelFileError(
            f"{path}: integrity digest mismatch: the file was edited or corrupted after it was "
            "written (refit or restore it)"
        )
    try:
        model = KoopmanModel(
            meta["dt_s"],
            Observables.from_meta(meta["observables"]),
            arrays["A_v"],
            arrays["B_v"],
            arrays["c_v"],
            input_convention=meta["input_convention"],
            training_delay_s=meta["training_delay_s"],
            metadata=meta["metadata"],
        )
        extra_meta = meta["extra_meta"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: inconsistent model content: {exc!r}") from exc
    _check_expected(path, "Δt", "s", model.dt_s, dt_s)
    _check_expected(path, "training delay", "s", model.training_delay_s, training_delay_s)
    if input_convention is not None and input_convention != model.input_convention:
        raise ModelFileError(
            f"{path}: model input convention {model.input_convention!r} differs from the "
            f"controller's {input_convention!r}"
        )
    extras = {
        name.removeprefix(EXTRA_PREFIX): a
        for name, a in arrays.items()
        if name.startswith(EXTRA_PREFIX)
    }
    return ModelFile(model, extras, extra_meta, meta)


def _read_members(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    arrays = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                if not name.endswith(".npy"):
                    raise ModelFileError(f"{path}: unexpected member {name!r}")
                data = zf.read(name)  # checks the member's CRC
                arrays[name.removesuffix(".npy")] = np.lib.format.read_array(
                    io.BytesIO(data), allow_pickle=False
                )
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ModelFileError(f"{path}: truncated or corrupted model file ({exc})") from exc
    return arrays


def _valid_name(name: object) -> bool:
    return (
        isinstance(name, str)
        and _NAME.match(name) is not None
        and all(part not in (".", "..") for part in name.split("/"))
    )


def _check_expected(
    path: Path, what: str, unit: str, stored: float, expected: float | None
) -> None:
    if expected is None:
        return
    if not math.isclose(stored, expected, rel_tol=0.0, abs_tol=DT_TOLERANCE_S):
        raise ModelFileError(
            f"{path}: model {what} {stored!r} {unit} differs from the requested "
            f"{expected!r} {unit}"
        )


def _digest(arrays: dict[str, np.ndarray], meta: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(_canonical(meta))
    return h.hexdigest()


def _canonical(meta: dict) -> bytes:
    return json.dumps(meta, sort_keys=True, separators=(",", ":")).encode("utf-8")


def _get(meta: object, key: str) -> object:
    return meta.get(key) if isinstance(meta, dict) else None
