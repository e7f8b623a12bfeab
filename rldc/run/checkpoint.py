"""Atomic, versioned training checkpoints, RNG state helpers and config fingerprints.

A checkpoint file is ``torch.save({"format_version", "meta", "payload"})``. The payload may hold
numpy arrays, dicts of ``bytes -> ndarray`` (tabular Q tables), torch state dicts and RNG
states. Numeric numpy arrays of 4 KiB or more are stored zlib-compressed, column-major (exact:
the same dtype, shape and bytes come back); a tabular checkpoint at the paper scale shrinks about
10x. Loading uses ``torch.load(weights_only=False)``, i.e. full unpickling: checkpoints are
trusted files written by this code; never load one from an untrusted source.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "config_fingerprint",
    "load_checkpoint",
    "numpy_rng_state",
    "save_checkpoint",
    "set_numpy_rng_state",
    "set_torch_rng_state",
    "torch_rng_state",
]

FORMAT_VERSION = 2  # 2: large numpy arrays zlib-compressed; version 1 files are still read
_READABLE = (1, 2)
_KEYS = ("format_version", "meta", "payload")
_PACKED = "__rldc_zlib_ndarray__"
_PACK_MIN_BYTES = 4096


def _pack(obj: Any) -> Any:
    """Replace numeric ndarrays of >= 4 KiB by compressed records (lists, tuples, dicts walked)."""
    if isinstance(obj, np.ndarray):
        if obj.nbytes >= _PACK_MIN_BYTES and obj.dtype.kind in "biufc?" and not obj.dtype.fields:
            # Column-major bytes compress far better for tables of small integer codes (state
            # keys); the compressed bytes travel as a uint8 tensor (torch.save stores tensors raw,
            # while pickled bytes are inflated by the latin-1 encoding of pickle protocol 2).
            order = "F" if obj.ndim == 2 else "C"
            data = zlib.compress(obj.tobytes(order=order), 1)
            blob = torch.frombuffer(bytearray(data), dtype=torch.uint8)
            return {_PACKED: 1, "dtype": obj.dtype.str, "shape": obj.shape, "order": order,
                    "data": blob}  # fmt: skip
        return obj
    if isinstance(obj, dict):
        return {k: _pack(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_pack(v) for v in obj]
    if isinstance(obj, tuple) and not hasattr(obj, "_fields"):
        return tuple(_pack(v) for v in obj)
    return obj


def _unpack(obj: Any) -> Any:
    """Inverse of :func:`_pack`."""
    if isinstance(obj, dict):
        if obj.get(_PACKED) == 1 and set(obj) == {_PACKED, "dtype", "shape", "order", "data"}:
            raw = zlib.decompress(obj["data"].numpy().tobytes())
            flat = np.frombuffer(raw, dtype=np.dtype(obj["dtype"]))
            return np.ascontiguousarray(flat.reshape(obj["shape"], order=obj["order"]))
        return {k: _unpack(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v) for v in obj]
    if isinstance(obj, tuple) and not hasattr(obj, "_fields"):
        return tuple(_unpack(v) for v in obj)
    return obj


class CheckpointError(ValueError):
    """A checkpoint cannot be written, read, or does not match this run."""


def _fsync_dir(directory: Path) -> None:
    """Best-effort fsync of a directory so a rename survives a crash (POSIX only)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(
    path: str | Path, payload: Mapping[str, Any], *, meta: Mapping[str, Any]
) -> None:
    """Atomically write a checkpoint: ``<path>.tmp`` in the same dir, fsync, ``os.replace``.

    On any failure the previous file at ``path`` is left intact and the temp file is removed.
    Objects that cannot be pickled raise CheckpointError; OS errors propagate unchanged.
    """
    path = Path(path)
    if not isinstance(meta, Mapping):
        raise CheckpointError(
            f"checkpoint {path}: meta must be a mapping, got {type(meta).__name__}"
        )
    if not isinstance(payload, Mapping):
        raise CheckpointError(
            f"checkpoint {path}: payload must be a mapping, got {type(payload).__name__}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    obj = {"format_version": FORMAT_VERSION, "meta": dict(meta), "payload": _pack(dict(payload))}
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        raise CheckpointError(f"cannot save checkpoint {path}: {exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _same(a: Any, b: Any) -> bool:
    try:
        result = a == b
        if isinstance(result, np.ndarray | torch.Tensor):
            return bool(result.all()) and np.shape(a) == np.shape(b)
        return bool(result)
    except Exception:  # noqa: BLE001 - fall back to a textual comparison
        return repr(a) == repr(b)


def load_checkpoint(
    path: str | Path,
    *,
    expect_meta: Mapping[str, Any] | None = None,
    map_location: str | torch.device | None = "cpu",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint` and return ``(meta, payload)``.

    Raises CheckpointError for a missing, unreadable, corrupt or truncated file, a wrong
    format version, or any ``expect_meta`` key whose saved value differs. Tensors are mapped to
    ``map_location`` (default CPU). Checkpoints are trusted files (full unpickling).
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path} cannot be read: {exc}") from exc
    try:
        obj = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated: {reason}") from exc
    if not isinstance(obj, dict) or any(key not in obj for key in _KEYS):
        found = sorted(obj) if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(
            f"checkpoint {path} is not an rldc checkpoint: expected keys {list(_KEYS)}, "
            f"found {found}"
        )
    version = obj["format_version"]
    if version not in _READABLE:
        raise CheckpointError(
            f"checkpoint {path} has format version {version!r}, this code reads version "
            f"{FORMAT_VERSION}"
        )
    meta, payload = obj["meta"], obj["payload"]
    if not isinstance(meta, dict) or not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path} is corrupt: meta and payload must be dicts")
    try:
        payload = _unpack(payload)
    except (zlib.error, ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path} is corrupt: {exc}") from exc
    if expect_meta:
        problems = []
        for key, expected in expect_meta.items():
            if key not in meta:
                problems.append(
                    f"checkpoint {path} was written without {key}, this run has {key}={expected!r}"
                )
            elif not _same(meta[key], expected):
                problems.append(
                    f"checkpoint {path} was written for {key}={meta[key]!r}, "
                    f"this run has {key}={expected!r}"
                )
        if problems:
            raise CheckpointError("; ".join(problems))
    return meta, payload


# --------------------------------------------------------------------------------------------
# RNG state


def numpy_rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A copy of the bit-generator state of ``rng`` (picklable dict)."""
    return copy.deepcopy(rng.bit_generator.state)


def set_numpy_rng_state(rng: np.random.Generator, state: Mapping[str, Any]) -> None:
    """Restore a state from :func:`numpy_rng_state` into ``rng`` (same bit generator type)."""
    expected = type(rng.bit_generator).__name__
    saved = state.get("bit_generator") if isinstance(state, Mapping) else None
    if saved != expected:
        raise CheckpointError(
            f"numpy RNG state is for bit generator {saved!r}, this generator uses {expected!r}"
        )
    rng.bit_generator.state = copy.deepcopy(dict(state))


def torch_rng_state() -> dict[str, Any]:
    """Global torch RNG state: ``{"cpu": ByteTensor, "cuda": [ByteTensor, ...] or None}``."""
    cuda = None
    if torch.cuda.is_available():
        cuda = [s.clone() for s in torch.cuda.get_rng_state_all()]
    return {"cpu": torch.get_rng_state().clone(), "cuda": cuda}


def set_torch_rng_state(state: Mapping[str, Any]) -> None:
    """Restore :func:`torch_rng_state`. CUDA states are restored for the devices present
    (ignored on a machine without CUDA)."""
    if not isinstance(state, Mapping) or "cpu" not in state:
        raise CheckpointError("torch RNG state must be a dict with a 'cpu' entry")
    torch.set_rng_state(torch.as_tensor(state["cpu"], dtype=torch.uint8).cpu())
    cuda = state.get("cuda")
    if cuda and torch.cuda.is_available():
        for device, device_state in enumerate(list(cuda)[: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(torch.as_tensor(device_state, dtype=torch.uint8).cpu(), device)


# --------------------------------------------------------------------------------------------
# config fingerprint


def _plain(value: Any, where: str) -> Any:
    """Nested mappings/sequences of JSON scalars; TypeError naming the key path otherwise."""
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
    if isinstance(value, np.ndarray | torch.Tensor):
        return _plain(value.tolist(), where)
    if isinstance(value, np.generic):
        return _plain(value.item(), where)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Sequence) and not isinstance(value, bytes | bytearray):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise TypeError(
        f"config value {where or '<root>'} has type {type(value).__name__}, cannot fingerprint"
    )


def _drop(tree: dict[str, Any], dotted: str) -> None:
    """Remove ``dotted`` ("a.b.c") from ``tree``; a flat key "a.b.c" is also honoured."""
    if dotted in tree:
        del tree[dotted]
        return
    head, sep, rest = dotted.partition(".")
    if sep and isinstance(tree.get(head), dict):
        _drop(tree[head], rest)


def config_fingerprint(cfg: Mapping[str, Any], ignore: Sequence[str] = ()) -> str:
    """Stable sha256 hex digest of a nested config (JSON, sorted keys).

    Dotted keys in ``ignore`` (e.g. ``"train.episodes"``) are removed first, so a resumed run
    may change them; absent keys are ignored. Works with plain dicts and OmegaConf configs.
    """
    if isinstance(ignore, str):
        ignore = (ignore,)
    tree = _plain(cfg, "")
    if not isinstance(tree, dict):
        raise TypeError(f"config_fingerprint needs a mapping, got {type(cfg).__name__}")
    for dotted in ignore:
        _drop(tree, dotted)
    text = json.dumps(tree, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
