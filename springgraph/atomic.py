"""All-or-nothing output: commands write into a staging folder that is moved in place on success.

A command that fails midway (an exception, Ctrl-C) leaves no half-written output and
no staging folder behind (docs/architecture.md, "All-or-nothing output"). The paths
are checked first by :mod:`springgraph.outputs`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from springgraph.errors import OutputPathError
from springgraph.outputs import OVERWRITE_HINT, check_output_dir, check_output_file


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing ancestors; returns the folders created, outermost first."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()][::-1]
    created = []
    try:
        for p in missing:
            p.mkdir()
            created.append(p)
    except OSError as exc:
        _remove_empty(created)
        raise OutputPathError(f"cannot create folder {p}: {exc.strerror or type(exc).__name__}") from None
    return created


def _remove_empty(created: list[Path]) -> None:
    """Remove the folders :func:`_make_parents` created, innermost first, where they are still empty."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            return


def _default_mode(mode: int) -> int:
    """``mode`` with the process umask applied (what ``mkdir``/``open`` give a new folder/file)."""
    umask = os.umask(0)
    os.umask(umask)
    return mode & ~umask


def _commit(staging: Path, out: Path, overwrite: bool, shown: str) -> None:
    """Move the finished ``staging`` folder to ``out`` (missing, empty, or replaced whole with ``overwrite``)."""
    if not out.exists():
        os.chmod(staging, _default_mode(0o777))  # mkdtemp makes 0700
        os.rename(staging, out)
        return
    if not out.is_dir():
        raise OutputPathError(f"output folder {shown} became a file while the command ran; nothing written")
    if not any(out.iterdir()):  # keep the user's (empty) folder itself: it may be a mount point or open elsewhere
        for src in staging.iterdir():
            os.replace(src, out / src.name)
        staging.rmdir()
        return
    if not overwrite:
        raise OutputPathError(f"output folder {shown} was filled while the command ran; nothing written "
                              f"({OVERWRITE_HINT})")
    trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    try:
        os.rename(out, trash / "old")
    except OSError as exc:  # e.g. a mount point: leave it as it was
        trash.rmdir()
        raise OutputPathError(f"cannot replace output folder {shown} ({exc.strerror or type(exc).__name__}); "
                              "nothing written: remove it or choose another folder") from None
    try:
        os.chmod(staging, _default_mode(0o777))
        os.rename(staging, out)
    except BaseException:
        os.rename(trash / "old", out)  # put the previous folder back
        trash.rmdir()
        raise
    shutil.rmtree(trash, ignore_errors=True)


@contextlib.contextmanager
def atomic_output_dir(out_dir: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty staging folder; on success it becomes ``out_dir``.

    ``out_dir`` is checked first (:func:`springgraph.outputs.check_output_dir`): it
    may be missing (missing parents are created), empty, or, with ``overwrite``,
    non-empty, and is then replaced whole (no file of an earlier run stays). On an
    exception (Ctrl-C included) the staging folder and any parents created for it
    are removed and nothing in ``out_dir`` changes.
    """
    shown = str(out_dir)
    out = check_output_dir(out_dir, overwrite)
    created = _make_parents(out.parent)
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    except OSError as exc:
        _remove_empty(created)
        raise OutputPathError(f"cannot write output folder {shown}: {exc.strerror or type(exc).__name__}") from None
    try:
        yield staging
        _commit(staging, out, overwrite, shown)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        _remove_empty(created)
        raise


@contextlib.contextmanager
def atomic_output_file(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; it is renamed onto ``path`` on success.

    An existing file at ``path`` is replaced (commands refuse that without
    ``--overwrite`` up front, :func:`springgraph.outputs.check_output_file`); an
    existing folder, a parent that is a file or an unwritable parent raise
    :class:`OutputPathError`. On an exception the temporary file and any parents
    created for it are removed.
    """
    target = check_output_file(path, overwrite=True)
    created = _make_parents(target.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    except OSError as exc:
        _remove_empty(created)
        raise OutputPathError(f"cannot write output file {path}: {exc.strerror or type(exc).__name__}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, _default_mode(0o666))  # mkstemp makes 0600; give the file normal permissions
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        _remove_empty(created)
        raise
