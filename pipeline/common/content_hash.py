"""Content hashes of input files, cached by (device, inode, size, mtime) so that a scan stays cheap.

A video's fingerprint must survive a copy (``cp -r`` without preserved times, a restore from backup,
a move to shared storage): size and modification time do not, so the fingerprint uses the file's
content. Hashing a 2 GB video takes seconds; the cache makes every later scan a ``stat`` plus one
indexed SQLite lookup per file. The cache is only an accelerator: a missing, stale or unwritable
cache gives the same hashes, just slower. It lives in ``$HOWTO3D_HASH_CACHE`` (default
``~/.cache/howto3d/content-hashes.sqlite3``), one per machine: each worker fills its own.
"""

from __future__ import annotations

import hashlib
import os
import sqlite3
from pathlib import Path

CHUNK = 1 << 20
_SCHEMA = """CREATE TABLE IF NOT EXISTS hashes (
    path TEXT NOT NULL, device INTEGER NOT NULL, inode INTEGER NOT NULL, size INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL, digest TEXT NOT NULL, PRIMARY KEY (path, device, inode, size, mtime_ns))"""


def cache_path() -> Path:
    default = Path.home() / ".cache" / "howto3d" / "content-hashes.sqlite3"
    return Path(os.environ.get("HOWTO3D_HASH_CACHE") or default)


def hash_file(path: Path) -> str:
    """BLAKE2b-128 of the file's bytes (hex)."""
    digest = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as fh:
        while block := fh.read(CHUNK):
            digest.update(block)
    return digest.hexdigest()


class _Cache:
    """The SQLite cache; every failure to use it degrades to hashing without it."""

    def __init__(self, path: Path) -> None:
        self.db: sqlite3.Connection | None = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(path, timeout=10)
            self.db.execute(_SCHEMA)
        except (OSError, sqlite3.Error):
            self.db = None

    def get(self, key: tuple) -> str | None:
        if self.db is None:
            return None
        try:
            row = self.db.execute("SELECT digest FROM hashes WHERE path=? AND device=? AND inode=? AND size=? "
                                  "AND mtime_ns=?", key).fetchone()
        except sqlite3.Error:
            return None
        return None if row is None else str(row[0])

    def put(self, key: tuple, digest: str) -> None:
        if self.db is None:
            return
        try:
            with self.db:
                self.db.execute("DELETE FROM hashes WHERE path=?", key[:1])  # one live entry per path
                self.db.execute("INSERT OR REPLACE INTO hashes VALUES (?, ?, ?, ?, ?, ?)", (*key, digest))
        except sqlite3.Error:
            pass

    def close(self) -> None:
        if self.db is not None:
            self.db.close()


# This process's hashes by (cache file, stat key): a plan asks for each video's fingerprint several times
# (model, descriptor, pair and training stamps), and each ask would otherwise open the SQLite cache again.
# Keyed by the same stat key as the cache, so a changed file is never answered from it.
_SEEN: dict[tuple, str] = {}


def content_hashes(files: list[Path]) -> list[tuple[str, int, str]]:
    """(name, size, content hash) of every readable file, in order; unreadable files are left out (the
    fingerprint then changes when they become readable)."""
    where = cache_path()
    cache: _Cache | None = None  # opened on the first file this process has not hashed yet
    out = []
    try:
        for f in files:
            try:
                st = f.stat()
                key = (str(f.absolute()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
                digest = _SEEN.get((where, key))
                if digest is None:
                    cache = cache or _Cache(where)
                    digest = cache.get(key)
                    if digest is None:
                        digest = hash_file(f)
                        cache.put(key, digest)
                    _SEEN[(where, key)] = digest
            except OSError:
                continue
            out.append((f.name, st.st_size, digest))
    finally:
        if cache is not None:
            cache.close()
    return out
