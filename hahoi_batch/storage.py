"""Where a dataset lives: a local directory or an object store behind an fsspec URI (``s3://``,
``gs://``, ``az://``, ``memory://``...).

A :class:`Root` names files by POSIX paths relative to it, so the layout code is the same for
both. The write guarantee differs in means, not in effect:

- local: every file is written under a temporary name and renamed (``atomic``);
- object store: one PUT of a whole object is atomic, so files are uploaded whole, and a shard is
  uploaded file by file with its manifest last (``export.shard``). Readers accept only shards with
  a manifest, so a killed upload leaves nothing they read.

Credentials and endpoints come from the filesystem's own environment (for S3:
``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL``...), as fsspec does.

Standard library only at import: fsspec is imported for URIs alone.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path, PurePosixPath


def is_uri(location: str | os.PathLike) -> bool:
    """Whether ``location`` names an fsspec filesystem other than the local one."""
    s = str(location)
    return "://" in s and not s.startswith("file://")


class StorageError(OSError):
    """An object store that cannot be reached or used as asked."""


class Root:
    """A directory on the local disk or under an fsspec URI.

    ``rel`` arguments are POSIX paths relative to the root (``"shards/shard-00000/manifest.json"``);
    ``""`` is the root itself.
    """

    def __init__(self, location: str | os.PathLike):
        location = str(location)
        self.remote = is_uri(location)
        if self.remote:
            import fsspec

            try:
                # no listings cache: other processes write the same store, and a stale listing
                # would hide a shard published since (or show one removed)
                self.fs, path = fsspec.core.url_to_fs(location, use_listings_cache=False)
            except (ImportError, ValueError) as e:
                raise StorageError(f"{location}: cannot open this filesystem ({e}); install its fsspec package (s3fs for s3://, gcsfs for gs://)") from None
            self.path = path.rstrip("/")
            self.uri = location.rstrip("/")
        else:
            self.fs = None
            self.path = str(Path(location.removeprefix("file://")))
            self.uri = self.path

    @classmethod
    def of(cls, location: "Root | str | os.PathLike") -> "Root":
        return location if isinstance(location, Root) else cls(location)

    def __repr__(self) -> str:
        return f"Root({self.uri!r})"

    def __str__(self) -> str:
        return self.uri

    # -- names ------------------------------------------------------------------------------------

    def join(self, rel: str = "") -> str:
        """The path of ``rel`` as the filesystem names it (a local path, or ``bucket/key``)."""
        return f"{self.path}/{rel}" if rel else self.path

    def display(self, rel: str = "") -> str:
        """``rel`` as users name it (a local path or a full URI), for messages."""
        return f"{self.uri}/{rel}" if rel else self.uri

    def child(self, rel: str) -> "Root":
        """The directory ``rel`` as a root of its own."""
        if self.remote:
            sub = Root.__new__(Root)
            sub.remote, sub.fs, sub.path, sub.uri = True, self.fs, self.join(rel), self.display(rel)
            return sub
        return Root(self.join(rel))

    def local(self, rel: str = "") -> Path:
        """The local path of ``rel``; only for a local root."""
        if self.remote:
            raise StorageError(f"{self.display(rel)}: not a local path")
        return Path(self.join(rel))

    @property
    def arrow_filesystem(self):
        """The filesystem to hand to pyarrow (None: local paths)."""
        return self.fs

    # -- reading ----------------------------------------------------------------------------------

    def exists(self, rel: str = "") -> bool:
        if not self.remote:
            return os.path.exists(self.join(rel))
        return self.fs.exists(self.join(rel))

    def is_file(self, rel: str) -> bool:
        if not self.remote:
            return os.path.isfile(self.join(rel))
        return self.fs.isfile(self.join(rel))

    def is_dir(self, rel: str = "") -> bool:
        if not self.remote:
            return os.path.isdir(self.join(rel))
        return self.fs.isdir(self.join(rel))

    def listdir(self, rel: str = "", dirs_only: bool = False) -> list[str]:
        """Names directly under ``rel`` (sorted); [] when it does not exist."""
        if not self.remote:
            d = Path(self.join(rel))
            if not d.is_dir():
                return []
            return sorted(p.name for p in d.iterdir() if not dirs_only or p.is_dir())
        path = self.join(rel)
        try:
            entries = self.fs.ls(path, detail=True)
        except FileNotFoundError:
            return []
        names = []
        for e in entries:
            if dirs_only and e.get("type") != "directory":
                continue
            name = PurePosixPath(e["name"].rstrip("/")).name
            if name and e["name"].rstrip("/") != path:
                names.append(name)
        return sorted(set(names))

    def files(self, rel: str = "") -> list[str]:
        """Every file under ``rel``, as paths relative to ``rel`` (sorted)."""
        if not self.remote:
            base = Path(self.join(rel))
            return sorted(p.relative_to(base).as_posix() for p in base.rglob("*") if p.is_file()) if base.is_dir() else []
        base = self.join(rel)
        try:
            found = self.fs.find(base)
        except FileNotFoundError:
            return []
        return sorted(PurePosixPath(f).relative_to(base).as_posix() for f in found if f.rstrip("/") != base)

    def open(self, rel: str, mode: str = "rb"):
        """A file object for reading (``rb``); writes go through :meth:`write_bytes`."""
        if "r" not in mode:
            raise ValueError("Root.open is for reading; use write_bytes / put_file")
        if not self.remote:
            return open(self.join(rel), mode)
        return self.fs.open(self.join(rel), mode)

    def read_bytes(self, rel: str) -> bytes:
        if not self.remote:
            return Path(self.join(rel)).read_bytes()
        return self.fs.cat_file(self.join(rel))

    def read_text(self, rel: str) -> str:
        return self.read_bytes(rel).decode("utf-8")

    @contextlib.contextmanager
    def local_dir(self, rel: str = "", scratch: str | os.PathLike | None = None):
        """A local directory holding ``rel``'s files: the directory itself when local, else a
        temporary download (removed afterwards) for readers that need real files (pxr, the
        validator's hashing)."""
        if not self.remote:
            yield Path(self.join(rel))
            return
        tmp = Path(tempfile.mkdtemp(prefix=".hahoi-download-", dir=scratch))
        try:
            for f in self.files(rel):
                dest = tmp / f
                dest.parent.mkdir(parents=True, exist_ok=True)
                self.fs.get_file(f"{self.join(rel)}/{f}", str(dest))
            yield tmp
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    # -- writing ----------------------------------------------------------------------------------

    def makedirs(self, rel: str = "") -> None:
        """Create ``rel`` (a no-op on an object store, which has no directories)."""
        if not self.remote:
            Path(self.join(rel)).mkdir(parents=True, exist_ok=True)

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Replace ``rel`` with ``data`` atomically (rename locally, one PUT remotely)."""
        if not self.remote:
            from hahoi_batch import atomic

            atomic.write_bytes(self.join(rel), data)
            return
        self.fs.pipe_file(self.join(rel), data)

    def write_text(self, rel: str, text: str) -> None:
        self.write_bytes(rel, text.encode("utf-8"))

    def put_file(self, local: str | os.PathLike, rel: str) -> None:
        """Copy a local file to ``rel`` (whole; atomic as :meth:`write_bytes`)."""
        if not self.remote:
            from hahoi_batch import atomic

            with atomic.atomic_path(self.join(rel)) as tmp:
                shutil.copyfile(local, tmp)
            return
        self.fs.put_file(str(local), self.join(rel))

    def remove_tree(self, rel: str) -> None:
        """Remove ``rel`` and everything under it; nothing when it does not exist."""
        if not self.remote:
            shutil.rmtree(self.join(rel), ignore_errors=True)
            return
        for f in self.files(rel):
            self.fs.rm_file(f"{self.join(rel)}/{f}")
