"""Run directories that never lie: one writer at a time, atomic summaries, strict JSON, strict resume.

- ``RunLock``: an exclusive ``flock`` on ``DIR/.lock``, held for the whole run and removed after it. The
  kernel drops the lock when the process ends however it ends, so a killed run leaves no stale lock
  (only the file, which the next writer takes over); a second writer gets a ``UserError`` naming the
  holder's pid.
- ``atomic_write_text``: a temporary file beside the target, flushed and renamed over it; on any
  ``OSError`` (disk full, permissions) the temporary file is removed and a one-line ``UserError`` raised,
  so a summary is either the old one or the new one, and no ``.tmp`` is left behind.
- ``dumps``: strict JSON (``allow_nan=False``): NaN and infinities become ``null``.
- ``read_records``: ``episodes.jsonl`` read strictly against the run's episode list (see its docstring).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

from .errors import UserError

RECORD_KEYS = ("index", "episode_id", "scene_id", "success", "spl", "soft_spl", "distance_to_goal", "steps")


def finite_or_none(obj):
    """A copy of a JSON-like object with every non-finite float replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj


def dumps(obj, indent: int | None = None) -> str:
    """Strict JSON: no NaN, no Infinity (they become null)."""
    return json.dumps(finite_or_none(obj), indent=indent, allow_nan=False)


def _strerror(e: OSError) -> str:
    return e.strerror or str(e)


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` atomically; nothing half-written stays behind on failure."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise UserError(f"cannot write '{path}': {_strerror(e)}") from None


class RunLock:
    """An exclusive lock on a run directory: ``DIR/.lock`` exists while a process holds it (its pid
    inside) and is removed on release; the kernel drops the lock of a killed process, so it never goes
    stale (the next writer takes over the file)."""

    def __init__(self, directory: Path):
        self.path = Path(directory) / ".lock"
        self.fd: int | None = None

    def __enter__(self) -> RunLock:
        import fcntl

        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise UserError(f"cannot write to run directory '{self.path.parent}': {_strerror(e)}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise UserError(
                    f"run directory '{self.path.parent}' is in use by another ans-debit process (pid {holder}); "
                    f"wait for it to finish or choose another --out"
                ) from None
            try:  # the holder we waited for may have removed the file: lock the one that is there
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            try:
                self.path.unlink()
            except OSError:
                pass
            os.close(self.fd)  # closing drops the flock
            self.fd = None


def read_records(path: Path, episodes: list) -> tuple[list[dict], bool]:
    """The finished episodes of a run (``episodes.jsonl``), checked against the run's ``episodes``.

    Returns (records in file order, whether the file must be rewritten). A torn last line (no newline and
    not a complete record: a run killed mid-write) is dropped, which is the only rewrite. Anything else
    wrong stops with a ``UserError`` naming the line, and the file is left alone: a line that is not a JSON
    record elsewhere, a record without the episode fields, an index that is not one of this run's
    episodes, an index seen before, or a record whose episode id or scene differs from this run's episode
    at that index (lines from another episode set)."""
    path = Path(path)
    if not path.exists():
        return [], False
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"cannot read '{path}': {e}") from None
    lines = text.split("\n")
    torn_tail = lines[-1] != ""  # the last line has no newline: written by a run that was killed
    body = lines if torn_tail else lines[:-1]
    records: list[dict] = []
    seen: dict[int, int] = {}
    fix = "move the bad line out of the file, or start a new run with another --out"
    for n, line in enumerate(body, 1):
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or any(k not in rec for k in RECORD_KEYS):
                raise ValueError("not an episode record")
        except ValueError as e:
            if torn_tail and n == len(body):  # a killed run's half-written last line: dropped
                break
            raise UserError(f"'{path}' line {n} is not a valid episode record ({e}); {fix}") from None
        i = rec["index"]
        if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < len(episodes):
            raise UserError(
                f"'{path}' line {n}: episode index {i!r} is not one of this run's {len(episodes)} episodes; {fix}"
            )
        if i in seen:
            raise UserError(f"'{path}' line {n} repeats episode index {i} (first on line {seen[i]}); {fix}")
        ep = episodes[i]
        if rec["episode_id"] != ep.episode_id or rec["scene_id"] != ep.scene_id:
            raise UserError(
                f"'{path}' line {n}: episode {i} is '{rec['episode_id']}' in '{rec['scene_id']}', but this run's "
                f"episode {i} is '{ep.episode_id}' in '{ep.scene_id}': the line comes from another episode set; {fix}"
            )
        seen[i] = n
        records.append(rec)
    # a torn tail is rewritten: dropped if it was half a record, given its newline if it was a whole one
    return records, torn_tail


def file_sha(path: Path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
