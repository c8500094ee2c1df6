"""Output-path checks, run before any compute (docs/architecture.md, "All-or-nothing output").

:func:`check_output_dir` and :func:`check_output_file` refuse, with an
:class:`~springgraph.errors.OutputPathError` naming the path, every output a
command could not write at its end: an existing file where a folder goes (and the
reverse), a parent that is a file, a folder that cannot be written (permissions,
read-only file system), an existing non-empty folder or existing file unless
``overwrite`` (``--overwrite``), and an output that would hold or replace one of
the command's inputs. Missing parent folders are fine: the writers create them
(:mod:`springgraph.atomic`). The checks write nothing that stays behind.
:func:`check_rerun_output` checks ``--rerun FILE.rrd`` (and that rerun-sdk is installed).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from springgraph.errors import MissingExtraError, OutputPathError

OVERWRITE_HINT = "pass --overwrite (library: overwrite=True) to replace it whole"


def _nearest_existing(path: Path) -> Path:
    """The deepest existing ancestor of ``path`` (``path`` itself excluded); a file there is refused."""
    for anc in path.parents:
        if anc.exists():
            return anc
    return Path(path.anchor)


def _check_parent(path: Path, shown: str, what: str) -> None:
    """The folders above ``path`` are (or can be made) folders we can write into."""
    anc = _nearest_existing(path)
    if not anc.is_dir():
        raise OutputPathError(f"cannot write {what} {shown}: {anc} is a file, not a folder")
    try:  # the real test: permissions, ACLs and read-only file systems alike (root ignores mode bits)
        os.rmdir(tempfile.mkdtemp(prefix=".springgraph-write-check-", dir=anc))
    except OSError as exc:
        raise OutputPathError(f"cannot write {what} {shown}: folder {anc} is not writable "
                              f"({exc.strerror or type(exc).__name__})") from None


def _check_inputs(out: Path, shown: str, inputs: Iterable[str | os.PathLike | None], what: str) -> None:
    """No input (or cache) may be the output or lie inside it: writing would delete or replace it."""
    for p in inputs:
        if p is None or str(p) == "":
            continue
        q = Path(p).expanduser().resolve()
        if q == out or (what == "output folder" and out in q.parents):
            raise OutputPathError(f"{what} {shown} {'is' if q == out else 'holds'} the input {p}: writing it "
                                  "would replace that input; choose another output path")


def _refuse_dangerous(out: Path, shown: str) -> None:
    """``--overwrite`` never replaces the current folder (or one holding it), the home folder or a root."""
    try:
        cwd = Path.cwd().resolve()
    except OSError:  # the current folder was deleted: nothing to protect
        cwd = None
    if cwd is not None and (out == cwd or out in cwd.parents):
        raise OutputPathError(f"refusing to replace {shown}: it is the current folder or holds it")
    if out == Path.home().resolve() or out == Path(out.anchor):
        raise OutputPathError(f"refusing to replace {shown}: it is the home folder or a file-system root")


def check_output_dir(path: str | os.PathLike, overwrite: bool = False,
                     inputs: Iterable[str | os.PathLike | None] = ()) -> Path:
    """Check that the output folder ``path`` can be written all or nothing; returns it absolute.

    Allowed: a missing folder (its missing parents are created when writing), an
    empty folder, or (``overwrite``) a non-empty folder, which the writer then
    replaces whole. Refused (:class:`OutputPathError`): an existing file, a parent
    that is a file, a parent that cannot be written, a non-empty folder without
    ``overwrite``, and an output that is or holds one of ``inputs``.
    """
    shown = str(path)
    if shown == "":
        raise OutputPathError("the output folder path is empty")
    out = Path(path).expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"output folder {shown} is an existing file; give a folder path")
    _check_inputs(out, shown, inputs, "output folder")
    if out.is_dir():
        if any(out.iterdir()):
            if not overwrite:
                raise OutputPathError(f"output folder {shown} exists and is not empty; choose a new folder or "
                                      f"{OVERWRITE_HINT}")
            _refuse_dangerous(out, shown)
        elif not os.access(out, os.W_OK | os.X_OK):
            raise OutputPathError(f"cannot write output folder {shown}: it is not writable")
    _check_parent(out, shown, "output folder")
    return out


def check_output_file(path: str | os.PathLike, overwrite: bool = False,
                      inputs: Iterable[str | os.PathLike | None] = ()) -> Path:
    """Check that the output file ``path`` can be written; returns it absolute.

    Refused (:class:`OutputPathError`): an existing folder, a parent that is a file
    or cannot be written, an existing file without ``overwrite``, and a path that is
    one of ``inputs``. Missing parents are created when writing.
    """
    shown = str(path)
    if shown == "":
        raise OutputPathError("the output file path is empty")
    out = Path(path).expanduser().resolve()
    if out.is_dir():
        raise OutputPathError(f"output file {shown} is an existing folder; give a file path")
    _check_inputs(out, shown, inputs, "output file")
    if out.exists() and not overwrite:
        raise OutputPathError(f"output file {shown} exists; choose another name or "
                              "pass --overwrite (library: overwrite=True) to replace it")
    _check_parent(out, shown, "output file")
    return out


def check_rerun_output(path: str | os.PathLike | None, overwrite: bool, out_dir: str | os.PathLike,
                       inputs: Iterable[str | os.PathLike | None] = ()) -> Path | None:
    """Check ``--rerun FILE.rrd`` before any compute; returns it absolute (None for no recording).

    Refused: rerun-sdk not installed (:class:`MissingExtraError`, naming the ``viz`` extra; found without
    importing it), what :func:`check_output_file` refuses, and the output folder ``out_dir`` itself
    (:class:`OutputPathError`). A path inside ``out_dir`` is fine: the recording is written after it.
    """
    if path is None:
        return None
    if importlib.util.find_spec("rerun") is None:
        raise MissingExtraError("--rerun needs rerun-sdk, which is not installed: install springgraph[viz] "
                                "(pip install 'springgraph[viz]')")
    out = check_output_file(path, overwrite, inputs=inputs)
    if out == Path(out_dir).expanduser().resolve():
        raise OutputPathError(f"--rerun {path} is the output folder (--out); give a file path such as {path}.rrd")
    return out
