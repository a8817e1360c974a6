"""What keeps concurrent, cancelled and killed batch runs from losing results (no bpy here).

- Output locks: `.NAME.flowmdm-lock` beside each output, made with O_CREAT|O_EXCL and holding the pid;
  a second process finds the output taken, a lock whose process is gone is stale and taken over.
- Signals: SIGINT / SIGTERM become `Cancelled` (exit 130 / 143), so `finally` blocks clean up.
- Temporary Blender user folders are tagged with the owner's pid; those of dead runs are removed at
  the next start, and only those (an untagged folder is never touched).
- Logging: one logger, "flowmdm.batch"; information on stdout, warnings and errors on stderr.
"""
from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Iterator

from .engine import model_core

LOGGER = "flowmdm.batch"
LOCK_SUFFIX = ".flowmdm-lock"
TEMP_PREFIX = "flowmdm-batch-"
OWNER_TAG = ".flowmdm-batch-owner"
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


class OutputTaken(Exception):
    """Another live batch process is writing this output."""


class Cancelled(BaseException):
    """SIGINT or SIGTERM; `exit_code` is 130 or 143. A BaseException, so per-job `except Exception` lets it by."""

    def __init__(self, exit_code: int):
        super().__init__(exit_code)
        self.exit_code = exit_code


def log() -> logging.Logger:
    return logging.getLogger(LOGGER)


class _StandardStreams(logging.Handler):
    """Resolves sys.stdout / sys.stderr at each record (they may be replaced, e.g. by pytest)."""

    PREFIX = {logging.WARNING: "warning: ", logging.ERROR: "error: ", logging.CRITICAL: "error: "}

    def emit(self, record: logging.LogRecord) -> None:
        stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
        stream.write(self.PREFIX.get(record.levelno, "") + record.getMessage() + "\n")
        stream.flush()


def configure_logging(level: str) -> None:
    logger = log()
    # by name: the repository's module and the installed extension's copy (bl_ext...) share the logger
    for handler in [h for h in logger.handlers if type(h).__name__ == _StandardStreams.__name__]:
        logger.removeHandler(handler)
    logger.addHandler(_StandardStreams())
    logger.setLevel(level.upper())
    logger.propagate = False


# ---- locks ----------------------------------------------------------------------------------------------
def lock_path(output: Path) -> Path:
    return output.with_name(f".{output.name}{LOCK_SUFFIX}")


def _holder(lock: Path) -> int | None:
    try:
        text = lock.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _create(lock: Path) -> bool:
    """Make the lock file holding this pid, atomically; False if it exists (O_EXCL: also a dangling link)."""
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as handle:
        handle.write(f"{os.getpid()}\n")
    return True


def acquire(output: Path) -> Path:
    """Create the output's lock file or raise OutputTaken; a lock left by a dead process is taken over."""
    lock = lock_path(output)
    lock.parent.mkdir(parents=True, exist_ok=True)
    if _create(lock):
        return lock
    holder = _holder(lock)
    if holder is not None and not model_core.pid_alive(holder):
        log().info(f"removing a stale lock {lock} (process {holder} is gone)")
        lock.unlink(missing_ok=True)
        if _create(lock):  # a second process racing for the same stale lock finds it taken here
            return lock
        holder = _holder(lock)
    who = f"process {holder}" if holder is not None else "another process"
    raise OutputTaken(f"output taken: {output} is being written by {who} (lock {lock.name}; "
                      f"delete it only if no other batch runs)")


@contextlib.contextmanager
def output_locks(outputs: list[Path]) -> Iterator[None]:
    """Hold a lock on every output for the block (all or none)."""
    held: list[Path] = []
    try:
        for output in outputs:
            held.append(acquire(output))
        yield
    finally:
        for lock in held:
            if _holder(lock) == os.getpid():
                lock.unlink(missing_ok=True)


# ---- signals --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def cancellable() -> Iterator[None]:
    """SIGINT / SIGTERM raise Cancelled for the block (main thread only); the old handlers come back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Cancelled(EXIT_CODES[signum])
    previous = {sig: signal.signal(sig, handler) for sig in EXIT_CODES}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


# ---- temporary Blender user folders ----------------------------------------------------------------------
def make_user_folder() -> str:
    """A new temporary folder, tagged with this process id so a later run can tell it was ours."""
    folder = tempfile.mkdtemp(prefix=TEMP_PREFIX)
    (Path(folder) / OWNER_TAG).write_text(f"{os.getpid()}\n")
    return folder


def remove_user_folder(folder: str) -> None:
    """Remove the folder; the extension link inside is unlinked, never followed."""
    shutil.rmtree(folder, ignore_errors=True)


def remove_stale_user_folders() -> list[Path]:
    """Folders made by `make_user_folder` in runs that were killed (tag present, process gone)."""
    alive = model_core.pid_alive
    removed = []
    for folder in Path(tempfile.gettempdir()).glob(f"{TEMP_PREFIX}*"):
        holder = _holder(folder / OWNER_TAG)
        if folder.is_dir() and not folder.is_symlink() and holder is not None and not alive(holder):
            remove_user_folder(str(folder))
            removed.append(folder)
    return removed
