"""Atomic file writes: the one home of "write beside the target, then ``os.replace``".

Every output that another process, a rerun or a resumed job may read (dataset manifests and run
records, checkpoints and weights, ONNX caches, evaluation reports, flow priors, track CSVs, run
metadata) is written through :func:`atomic_open`, :func:`write_bytes` or :func:`write_text`:

- the data goes to a new hidden file in the target's directory (``.<name>.<random>.tmp``, created
  exclusively, so two writers of the same target never share one; its permissions follow the
  umask like any new file), then ``os.replace`` moves it over the target in one step;
- a reader sees the old complete file or the new complete one, never a torn one; of two
  concurrent writers, the last complete file wins;
- a write that fails (an exception inside the ``with`` block, a full disk) removes its temporary
  file and leaves the target as it was; only a killed process can leave a ``.tmp`` behind.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_open", "write_bytes", "write_text"]


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", *, encoding: str = "utf-8",
                newline: str | None = None) -> Iterator[IO[Any]]:
    """A file object (``mode`` "w" text or "wb" binary) whose content replaces ``path`` when
    the ``with`` block ends without an exception; the parent directory is created if needed."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode {mode!r} is not 'w' or 'wb'")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
    text = mode == "w"
    try:
        with open(tmp, "x" if text else "xb", encoding=encoding if text else None,
                  newline=newline if text else None) as f:
            yield f
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """``data`` to ``path``, atomically (module docstring)."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8") -> None:
    """``text`` to ``path``, atomically (module docstring)."""
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)
