"""Output files that never destroy what the user has: checked first, written beside, renamed into place.

`check_output` refuses a symlink, a folder, one of the command's own inputs, and (without overwrite) an
existing file. `atomic_output` yields a temporary path in the target's folder (same suffix, so Blender and
FFmpeg pick the right format) and renames it into place only when the block succeeds, so a reader never
sees half a file and a crash leaves the old file as it was. Temporaries carry a tag with the writer's pid;
`remove_stale_temporaries` removes those whose writer is gone. Standard library only (no torch, no bpy).
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterable, Iterator

TEMP_TAG = ".flowmdm-tmp-"


class OutputError(ValueError):
    """An output path that must not be written; the message names the path and the fix."""


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path: str | os.PathLike, inputs: Iterable[str | os.PathLike | None] = (),
                 overwrite: bool = False, flag: str = "--out") -> Path:
    """The path, or OutputError: a symlink, a folder, one of `inputs`, or an existing file without overwrite."""
    path = Path(path).expanduser()
    if os.path.islink(path):
        raise OutputError(f"{flag} {path} is a symbolic link; give the real file path (outputs never "
                          f"write through links)")
    if path.is_dir():
        raise OutputError(f"{flag} {path} is a folder; give a file path")
    for source in inputs:
        if source is not None and (_same_file(path, Path(source).expanduser())
                                   or path.resolve() == Path(source).expanduser().resolve()):
            raise OutputError(f"{flag} {path} is also an input of this command ({source}); "
                              f"choose another output path")
    if path.exists() and not overwrite:
        raise OutputError(f"{path} exists; pass --overwrite to replace it")
    return path


def temporary_path(path: Path) -> Path:
    """Where `path` is written before the rename: same folder, same suffix, tagged with this pid."""
    return path.with_name(f".{path.stem}{TEMP_TAG}{os.getpid()}{path.suffix}")


def publish(temporary: Path, path: Path, overwrite: bool = True) -> None:
    """Rename `temporary` onto `path`. Without overwrite the rename fails if `path` appeared meanwhile
    (a hard link is created only when the name is free); the temporary is removed either way."""
    if os.path.islink(path):
        temporary.unlink(missing_ok=True)
        raise OutputError(f"{path} became a symbolic link while it was written; nothing was replaced")
    if overwrite:
        os.replace(temporary, path)
        return
    try:
        os.link(temporary, path)
    except FileExistsError:
        temporary.unlink(missing_ok=True)
        raise OutputError(f"{path} appeared while it was being written; pass --overwrite to replace it") from None
    except OSError:  # a file system without hard links: the check just before is the best we can do
        if path.exists():
            temporary.unlink(missing_ok=True)
            raise OutputError(f"{path} exists; pass --overwrite to replace it") from None
        os.replace(temporary, path)
        return
    temporary.unlink()


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it into place, on any error remove it."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_path(path)
    temporary.unlink(missing_ok=True)
    try:
        yield temporary
        if not temporary.exists():
            raise OutputError(f"nothing was written for {path}")
        publish(temporary, path, overwrite)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove this module's temporaries in `folder` whose writing process no longer exists."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for candidate in folder.glob(f".*{TEMP_TAG}*"):
        pid_text = candidate.name.split(TEMP_TAG, 1)[1].split(".", 1)[0]
        if pid_text.isdigit() and not pid_alive(int(pid_text)) and not candidate.is_symlink():
            candidate.unlink(missing_ok=True)
            removed.append(candidate)
    return removed
