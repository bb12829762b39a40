"""A job's corpus: its config (``Corpus``) and its enumeration: directories, globs, manifest files
and fsspec URIs -> items.

Every item gets a stable ``sequence_id`` (the sidecar's ``sequence_id``, else the input's path
relative to its corpus root with separators turned into ``--``, see :func:`make_id`; inputs that
differ only in extension or punctuation, ``clip.mp4`` and ``clip.mov``, each get their path's hash
appended), and the list is sorted by id, so shard assignment is deterministic. Problems of the corpus as a whole (a missing directory, a
manifest entry escaping the manifest's directory, two inputs with one id) raise CorpusError before
any work starts; problems of one input (a corrupt video, a malformed sidecar) are left to the
ingest stage, which fails only that sequence.
"""

from __future__ import annotations

import fnmatch
import glob
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field

from hahoi_batch import layout
from hahoi_batch.configbase import Strict

SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")
SYNTH_SUFFIX = ".synth.json"
GLOB_CHARS = "*?["


class DemoCorpus(Strict):
    """Synthetic inputs to generate into the first corpus directory when absent (demo and
    benchmark jobs): ``*.synth.json`` specs, or with ``render`` rendered videos with sidecars plus
    their ground-truth dataset in ``<corpus>/ground_truth``."""

    sequences: int = Field(6, ge=1, le=100_000)
    frames: int = Field(60, ge=2)
    fps: float = Field(30.0, gt=0)
    seed: int = Field(0, ge=0)
    render: bool = Field(False, description="Render videos (hahoi-batch synth) instead of writing specs.")
    videos: int = Field(0, ge=0, le=10_000, description="Also render this many videos (with sidecars and their ground truth) into <corpus>/videos, next to the specs.")
    size: str = Field("640x480", pattern=r"^[0-9]+x[0-9]+$", description="Rendered video size WIDTHxHEIGHT.")
    camera: Literal["static", "orbit", "handheld"] = Field("static", description="Rendered camera motion.")


class Corpus(Strict):
    """Where the inputs are.

    ``inputs`` entries are directories (searched recursively with ``include``), glob patterns,
    manifest files (``*.txt`` one URI per line, or ``*.jsonl`` with a ``uri`` key; relative entries
    are resolved against the manifest's directory and must stay inside it), or fsspec URIs
    (``file://``, ``s3://``... when the filesystem package and credentials are installed).
    """

    inputs: list[str] = Field(min_length=1)
    include: list[str] = Field(default_factory=lambda: ["*.mp4", "*.mov", "*.mkv", "*.avi", "*.webm", "*.m4v", "*.synth.json"])
    generate: DemoCorpus | None = None


class CorpusError(ValueError):
    """The corpus as configured cannot be enumerated."""


@dataclass(frozen=True)
class CorpusItem:
    """One input of the corpus.

    uri: as given or found (a local path or an fsspec URI).
    kind: "video" or "synth" (a ``*.synth.json`` spec).
    sidecar: URI of the sidecar, when one exists next to the input.
    """

    sequence_id: str
    uri: str
    kind: str
    sidecar: str | None


def _is_remote(uri: str) -> bool:
    return "://" in uri and not uri.startswith("file://")


def _local(uri: str) -> str:
    return uri.removeprefix("file://")


def _kind(name: str) -> str:
    return "synth" if name.endswith(SYNTH_SUFFIX) else "video"


def _stem(name: str) -> str:
    if name.endswith(SYNTH_SUFFIX):
        return name[: -len(SYNTH_SUFFIX)]
    return name.rsplit(".", 1)[0] if "." in name else name


def make_id(rel: str) -> str:
    """'sub/dir/clip.mp4' -> 'sub--dir--clip' (a safe file name). Characters outside
    ``[A-Za-z0-9._-]`` become ``_``; where a name held non-ASCII letters (``café.mp4``,
    ``日本語.mp4``), 8 hex digits of the path's SHA-256 follow, so that such names stay distinct."""
    import hashlib

    parts = [p for p in rel.replace("\\", "/").split("/") if p]
    parts[-1] = _stem(parts[-1])
    ident = "--".join(SAFE_ID.sub("_", p) for p in parts).strip("._-")
    if not all(p.isascii() for p in parts):
        ident = f"{ident}-{path_hash(rel)}" if ident else f"u-{path_hash(rel)}"
    ident = ident or "sequence"
    if len(ident) > 128:
        ident = ident[:111] + "-" + hashlib.sha256(ident.encode()).hexdigest()[:16]
    return ident


def path_hash(rel: str) -> str:
    """8 hex digits of the SHA-256 of a corpus-relative path (POSIX separators): what tells apart
    inputs whose derived ids would be equal."""
    import hashlib

    return hashlib.sha256(rel.replace("\\", "/").encode("utf-8")).hexdigest()[:8]


def _fs(uri: str):
    import fsspec

    try:
        return fsspec.core.url_to_fs(uri)
    except (ImportError, ValueError) as e:
        raise CorpusError(f"{uri}: cannot open this filesystem ({e}); install its fsspec package (e.g. s3fs for s3://)") from None


def _sidecar_for(uri: str, exists) -> str | None:
    """``clip.mp4.json`` or ``clip.json`` next to ``clip.mp4`` (``x.json`` next to ``x.synth.json``)."""
    base = uri[: -len(SYNTH_SUFFIX)] if uri.endswith(SYNTH_SUFFIX) else uri.rsplit(".", 1)[0]
    for cand in (uri + ".json", base + ".json"):
        if exists(cand):
            return cand
    return None


def _matches(name: str, include: list[str]) -> bool:
    return any(fnmatch.fnmatch(name.lower(), pat.lower()) for pat in include)


def _from_dir(root: str, include: list[str]) -> list[tuple[str, str]]:
    """(uri, path relative to root) of every matching file under a directory."""
    if _is_remote(root):
        fs, path = _fs(root)
        proto = root.split("://", 1)[0]
        return [
            (f"{proto}://{p}", p[len(path):].lstrip("/"))
            for p in sorted(fs.find(path))
            if _matches(p.rsplit("/", 1)[-1], include)
        ]
    base = Path(_local(root))
    return [
        (str(p), p.relative_to(base).as_posix())
        for p in sorted(base.rglob("*"))
        # a dangling symlink is kept: the user meant it as an input, and its record says it is missing
        if (p.is_file() or (p.is_symlink() and not p.exists())) and _matches(p.name, include)
        and not any(part.startswith(".") for part in p.relative_to(base).parts)
    ]


def _from_glob(pattern: str) -> list[tuple[str, str]]:
    fixed = []
    for part in Path(_local(pattern)).parts:
        if any(c in part for c in GLOB_CHARS):
            break
        fixed.append(part)
    base = Path(*fixed) if fixed else Path(".")
    if _is_remote(pattern):
        fs, path = _fs(pattern)
        proto = pattern.split("://", 1)[0]
        return [(f"{proto}://{p}", p.rsplit("/", 1)[-1]) for p in sorted(fs.glob(path))]
    return [(p, Path(p).relative_to(base).as_posix()) for p in sorted(glob.glob(_local(pattern), recursive=True)) if Path(p).is_file()]


def _from_manifest(path: str) -> list[tuple[str, str]]:
    """Entries of a ``.txt`` (one URI per line, '#' comments) or ``.jsonl`` ({"uri": ...}) file.

    Relative entries are resolved against the manifest's directory and must stay inside it.
    """
    p = Path(_local(path))
    root = p.resolve().parent
    out = []
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise CorpusError(f"{path}: cannot read manifest ({e})") from None
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if p.suffix == ".jsonl":
            try:
                entry = json.loads(line)
                uri = entry["uri"]
            except (ValueError, KeyError, TypeError):
                raise CorpusError(f"{path}:{n}: expected a JSON object with a 'uri' key, found {line[:80]!r}") from None
        else:
            uri = line
        if _is_remote(uri):
            out.append((uri, uri.split("://", 1)[1].split("/", 1)[-1]))
            continue
        local = Path(_local(uri))
        if local.is_absolute():
            out.append((str(local), local.name))
            continue
        resolved = (root / local).resolve()
        if not resolved.is_relative_to(root):
            raise CorpusError(f"{path}:{n}: entry {uri!r} escapes the manifest's directory {root}")
        out.append((str(resolved), resolved.relative_to(root).as_posix()))
    return out


def _exists(uri: str) -> bool:
    if _is_remote(uri):
        fs, path = _fs(uri)
        return fs.exists(path)
    return Path(_local(uri)).is_file()


def enumerate_corpus(corpus: Corpus) -> list[CorpusItem]:
    """All items of the corpus, sorted by sequence id. Raises CorpusError for corpus-level problems."""
    found: list[tuple[str, str]] = []
    for entry in corpus.inputs:
        local = _local(entry)
        if any(c in entry for c in GLOB_CHARS):
            found.extend(_from_glob(entry))
        elif _is_remote(entry):
            fs, path = _fs(entry)
            if fs.isdir(path):
                found.extend(_from_dir(entry, corpus.include))
            elif fs.exists(path):
                found.append((entry, path.rsplit("/", 1)[-1]))
            else:
                raise CorpusError(f"corpus input {entry}: not found")
        elif Path(local).is_dir():
            found.extend(_from_dir(local, corpus.include))
        elif Path(local).is_file() and Path(local).suffix in (".txt", ".jsonl"):
            found.extend(_from_manifest(local))
        elif Path(local).is_file():
            found.append((local, Path(local).name))
        else:
            raise CorpusError(f"corpus input {entry}: no such file or directory")

    named: list[tuple[str, bool, str, str, str | None]] = []  # (id, explicit, uri, rel, sidecar)
    derived: dict[str, set[str]] = {}
    for uri, rel in found:
        sidecar = _sidecar_for(uri, _exists)
        sid, explicit = make_id(rel), False
        if sidecar and not _is_remote(sidecar):
            try:  # an explicit id wins; a malformed sidecar is the ingest stage's error to report
                given = json.loads(Path(sidecar).read_text(encoding="utf-8")).get("sequence_id")
                if isinstance(given, str) and layout.is_sequence_id(given):
                    sid, explicit = given, True
            except (OSError, ValueError, AttributeError):
                pass
        named.append((sid, explicit, uri, rel, sidecar))
        if not explicit:
            derived.setdefault(sid, set()).add(uri)
    items: dict[str, CorpusItem] = {}
    for base, explicit, uri, rel, sidecar in named:
        sid = base
        if not explicit and len(derived[base]) > 1:  # clip.mp4 and clip.mov: each gets its path's hash
            sid = f"{base[:119]}-{path_hash(rel)}"
        item = CorpusItem(sid, uri, _kind(uri), sidecar)
        if sid in items and items[sid].uri != uri:  # the same relative path under two inputs, or one explicit id twice
            raise CorpusError(f"two corpus inputs map to sequence id {base!r}: {items[sid].uri} and {uri}; set 'sequence_id' in a sidecar")
        items[sid] = item
    if not items:
        raise CorpusError(f"corpus {corpus.inputs}: no inputs found (include patterns {corpus.include})")
    return [items[k] for k in sorted(items)]


def output_inside_corpus(output: str, corpus: Corpus) -> str | None:
    """The corpus entry that contains ``output``, if any (converted files must not become inputs)."""
    out = Path(output).resolve()
    for entry in corpus.inputs:
        if _is_remote(entry):
            continue
        parts = []
        for part in Path(_local(entry)).parts:
            if any(c in part for c in GLOB_CHARS):
                break
            parts.append(part)
        base = Path(*parts) if parts else Path(".")
        if base.is_file():
            continue
        base = base.resolve()
        if out == base or out.is_relative_to(base):
            return entry
    return None
