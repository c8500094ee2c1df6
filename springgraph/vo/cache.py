"""VO result cache: one JSON file per (video bytes, settings), keyed by SHA-256, written atomically."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path

from springgraph.atomic import atomic_output_file
from springgraph.errors import OutputPathError
from springgraph.jsonable import write_json
from springgraph.vo.result import CACHE_VERSION, VOResult

DEFAULT_CACHE_DIR = Path("~/.cache/springgraph/vo")


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def cache_key(video_path: str | os.PathLike, settings: dict) -> str:
    """Key of a VO run: hash of the video bytes, the settings (JSON, sorted keys) and :data:`CACHE_VERSION`."""
    h = hashlib.sha256()
    h.update(file_sha256(video_path).encode())
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(str(CACHE_VERSION).encode())
    return h.hexdigest()[:32]


def cache_file(video_path: str | os.PathLike, settings: dict, cache_dir: str | os.PathLike | None) -> Path:
    """The cache file of a VO run under ``cache_dir`` (default :data:`DEFAULT_CACHE_DIR`)."""
    root = Path(cache_dir).expanduser() if cache_dir is not None else DEFAULT_CACHE_DIR.expanduser()
    return root / f"{cache_key(video_path, settings)}.json"


def load_cached(path: Path) -> VOResult | None:
    """The cached result at ``path`` (``from_cache`` set), or ``None`` when absent or unreadable."""
    if not path.is_file():
        return None
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        result = VOResult.from_dict(json.loads(path.read_text()))
        result.from_cache = True
        return result
    return None


def store_cached(path: Path, result: VOResult) -> None:
    """Write ``result`` to ``path`` atomically; a cache that cannot be written is skipped."""
    with contextlib.suppress(OSError, OutputPathError):
        with atomic_output_file(path) as tmp:
            write_json(tmp, result.to_dict(), indent=None)
