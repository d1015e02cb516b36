"""One writer per directory: training runs, datasets and token stores refuse a second writer.

    with exclusive(run_dir, "training run", option="run_dir"):
        ...  # a second process asking for run_dir meanwhile gets one InputError line (exit 2)

The lock is `fcntl.flock` on a small file beside the folder, `<dir>.lock` (beside, not inside:
datasets and token stores are renamed into place as a whole when finished, and a job refused
on bad input leaves no folder behind). The kernel drops it when
its process ends, however it ends, so a lock left by a killed writer is free: the next writer
takes it over with a note naming the dead owner (the file still holds the owner's PID, host and
start time until a clean exit empties it). Two writers on one folder used to both run, writing
every metric twice and replacing each other's checkpoints. Whoever takes the lock first removes
the temporary files a killed writer left (`leftovers`), with a note.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from gr2jax.errors import InputError


def lock_file_of(path: str | Path) -> Path:
    """`<path>.lock`, beside the folder it guards."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


def _read_owner(fd: int) -> dict | None:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 4096).decode("utf-8", "replace")
    try:
        owner = json.loads(text)
    except json.JSONDecodeError:
        return None
    return owner if isinstance(owner, dict) else None


def _describe(owner: dict | None) -> str:
    if not owner:
        return "another process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(owner.get("started", 0)))
    return f"pid {owner.get('pid')} on {owner.get('host')}, since {since}"


@contextlib.contextmanager
def exclusive(path: str | Path, what: str, *, option: str) -> Iterator[Path]:
    """Hold the lock of `path` for the block; a second holder is refused at once (InputError
    naming the owner and `option`, the setting that names another folder)."""
    lock = lock_file_of(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = _read_owner(fd)
            raise InputError(
                f"{path} is being written by another {what} ({_describe(owner)}); wait for it "
                f"to end or name another {option}="
            ) from None
        left = _read_owner(fd)
        if left:  # a writer that ended without emptying the file: killed, or crashed
            print(f"note: {path}: taking over the lock left by {_describe(left)}", file=sys.stderr)
        owner = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(owner).encode())
        removed = remove_leftovers(path)
        if removed:
            print(
                f"note: {path}: removed {len(removed)} unfinished temporary file(s) of a write "
                f"that was killed ({', '.join(p.name for p in removed[:3])}"
                f"{', ...' if len(removed) > 3 else ''})",
                file=sys.stderr,
            )
        try:
            yield lock
        finally:
            os.ftruncate(fd, 0)  # a clean end: the next writer has nothing to take over
    finally:
        os.close(fd)  # closing the descriptor releases the flock


def leftovers(path: str | Path) -> list[Path]:
    """The temporary files and folders an unfinished write of `path` leaves (a process killed
    mid-write never renames them into place): a checkpoint's `path/.tmp_step_*`, an atomic
    file's `path/.<name>.*.tmp`, a token store's staging `.tmp_<name>_*` beside it, a dataset
    episode's `<path>.partial/episodes/.tmp-*`. Only the lock's holder may remove them: no
    other writer of `path` is alive then."""
    path = Path(path)
    found = []
    if path.is_dir():
        found += path.glob(".tmp_*")
        found += path.glob(".*.tmp")
    found += path.parent.glob(f".tmp_{path.name}_*")
    found += path.with_name(path.name + ".partial").joinpath("episodes").glob(".tmp-*")
    return sorted(found)


def remove_leftovers(path: str | Path) -> list[Path]:
    """Remove `leftovers(path)`; returns what was removed."""
    removed = leftovers(path)
    for p in removed:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return removed
