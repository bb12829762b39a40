"""Typed stage outputs <-> ``.npz`` files, without pickle.

A dataclass tree (arrays, numbers, strings, lists, dicts and nested dataclasses) is flattened into
npz entries: arrays as themselves, everything else into one JSON document stored as a uint8 array
(``__meta__``). Loading is ``np.load(allow_pickle=False)`` plus the dataclass types named by the
caller, so a file can never make the loader construct an arbitrary object.
"""

from __future__ import annotations

import dataclasses
import io
import json
import typing
from pathlib import Path

import numpy as np

from hahoi_batch import atomic


def _flatten(obj, key: str, arrays: dict):
    if dataclasses.is_dataclass(obj):
        return {"__dc__": type(obj).__name__, **{f.name: _flatten(getattr(obj, f.name), f"{key}/{f.name}", arrays) for f in dataclasses.fields(obj)}}
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return {"__list__": [_flatten(x, f"{key}/{i}", arrays) for i, x in enumerate(obj.tolist())]}
        arrays[key] = obj
        return {"__array__": key}
    if isinstance(obj, dict):
        return {"__dict__": {str(k): _flatten(v, f"{key}/{k}", arrays) for k, v in obj.items()}}
    if isinstance(obj, (list, tuple)):
        return {"__list__" if isinstance(obj, list) else "__tuple__": [_flatten(x, f"{key}/{i}", arrays) for i, x in enumerate(obj)]}
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store {type(obj).__name__} at {key}")


def dumps(obj) -> bytes:
    """Serialise a dataclass tree to npz bytes."""
    arrays: dict = {}
    meta = _flatten(obj, "", arrays)
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **{k.lstrip("/") or "_": v for k, v in arrays.items()})
    return buf.getvalue()


def save(path: str | Path, obj) -> None:
    """Atomically write ``obj`` to ``path``."""
    atomic.write_bytes(path, dumps(obj))


def _types_of(cls) -> dict:
    """All dataclass types reachable from ``cls``'s annotations, by name."""
    out = {}
    stack = [cls]
    while stack:
        c = stack.pop()
        if c.__name__ in out:
            continue
        out[c.__name__] = c
        for hint in typing.get_type_hints(c).values():
            for t in _walk_hint(hint):
                if dataclasses.is_dataclass(t):
                    stack.append(t)
    return out


def _walk_hint(hint):
    yield hint
    for arg in typing.get_args(hint):
        yield from _walk_hint(arg)


def _build(node, arrays, types):
    if isinstance(node, dict):
        if "__dc__" in node:
            cls = types.get(node["__dc__"])
            if cls is None:
                raise ValueError(f"unexpected type {node['__dc__']!r} in stored object")
            return cls(**{k: _build(v, arrays, types) for k, v in node.items() if k != "__dc__"})
        if "__array__" in node:
            return arrays[node["__array__"].lstrip("/") or "_"]
        if "__dict__" in node:
            return {k: _build(v, arrays, types) for k, v in node["__dict__"].items()}
        if "__list__" in node:
            return [_build(v, arrays, types) for v in node["__list__"]]
        if "__tuple__" in node:
            return tuple(_build(v, arrays, types) for v in node["__tuple__"])
    return node


def loads(data: bytes, cls):
    """Rebuild an object of dataclass ``cls`` from :func:`dumps` bytes."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
        meta = json.loads(z["__meta__"].tobytes().decode())
    obj = _build(meta, arrays, _types_of(cls))
    if not isinstance(obj, cls):
        raise ValueError(f"stored object is a {type(obj).__name__}, expected {cls.__name__}")
    return obj


def load(path: str | Path, cls):
    return loads(Path(path).read_bytes(), cls)
