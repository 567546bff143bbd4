"""Writing output files safely and reading input files within a size limit.

Writing
    Every file the planner writes goes through :func:`atomic_path` (or the helpers built on it,
    :func:`write_text`, :func:`write_bytes`, :func:`write_json`): the content is written to a
    temporary file in the target's own folder, flushed and ``fsync``-ed, and only then renamed
    over the target with :func:`os.replace`. A failed or interrupted write (disk full, file-size
    limit, Ctrl-C, an exception in the writer) removes the temporary file and leaves the previous
    file untouched. :func:`check_writable` / :func:`check_writable_dir` test an output path
    *before* any work, so that an unwritable ``--out`` fails at once, not after the solve.

JSON
    :func:`dumps_json` writes strict JSON (``allow_nan=False``): a NaN or infinity anywhere is an
    :class:`~planner.errors.OutputFileError` naming the offending key, raised before anything is
    written (producers write ``null`` with a documented meaning instead).

Reading
    :func:`read_limited` reads a plain, ``.gz`` or ``.bz2`` file in chunks and stops with
    :class:`~planner.errors.InputTooLargeError` as soon as more than ``max_bytes`` *inflated*
    bytes have come out, so a decompression bomb costs at most ``max_bytes`` of memory (and
    :func:`inflate_to_file` the same on disk, with one chunk in memory).
"""

from __future__ import annotations

import bz2
import contextlib
import gzip
import json
import math
import os
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

from planner.errors import (
    InputFileError,
    InputNotFoundError,
    InputTooLargeError,
    OutputFileError,
    ParameterError,
)

#: Default cap on the bytes of one input file after decompression (CLI ``--max-input-mb``).
MAX_INPUT_BYTES = 2 * 1024**3
#: Bytes read per chunk while streaming an input.
CHUNK_BYTES = 1 << 20
_UMASK = os.umask(0o022)  # read once at import (os.umask can only be read by setting it)
os.umask(_UMASK)


# --------------------------------------------------------------------------------------------
# Output paths
# --------------------------------------------------------------------------------------------


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe_dir(folder: Path, what: str, target: Path) -> None:
    """Create and delete a temporary file in ``folder`` (``os.access`` is wrong for root)."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".planner-probe-")
    except OSError as exc:
        raise OutputFileError(
            f"Cannot write the {what} {str(target)!r}: folder {str(folder)!r} is not writable "
            f"({exc.strerror or exc})."
        ) from None
    os.close(fd)
    os.unlink(name)


def check_writable(path: str | Path, *, what: str = "output file") -> Path:
    """Check, before any work, that ``path`` can be written as a regular file.

    The path must not be a folder or a special file (``/dev/full``); an existing file must be
    writable; its nearest existing parent must be a writable folder (missing folders below it
    are created when the file is written).

    Raises
    ------
    OutputFileError
    """
    p = Path(path)
    if str(path) == "":
        raise OutputFileError(f"The {what} path is empty.")
    if p.is_dir():
        raise OutputFileError(f"The {what} {str(p)!r} is a folder; give a file name.")
    if p.exists():
        if not p.is_file():
            raise OutputFileError(
                f"The {what} {str(p)!r} exists and is not a regular file; give another path."
            )
        if not os.access(p, os.W_OK):
            raise OutputFileError(f"The {what} {str(p)!r} is read-only.")
    base = _nearest_existing(p.parent)
    if not base.is_dir():
        raise OutputFileError(
            f"Cannot write the {what} {str(p)!r}: {str(base)!r} is a file, not a folder."
        )
    _probe_dir(base, what, p)
    return p


def check_writable_dir(path: str | Path, *, what: str = "output folder") -> Path:
    """Check, before any work, that ``path`` is (or can be created as) a writable folder.

    Raises
    ------
    OutputFileError
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputFileError(
            f"The {what} {str(p)!r} exists and is not a folder; give a folder name."
        )
    base = _nearest_existing(p)
    if not base.is_dir():
        raise OutputFileError(
            f"Cannot create the {what} {str(p)!r}: {str(base)!r} is a file, not a folder."
        )
    _probe_dir(base, what, p)
    return p


@contextlib.contextmanager
def atomic_path(path: str | Path, *, what: str = "output file") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary file keeps the target's suffix (writers such as laspy or matplotlib choose
    the format from it). After the body returns, the file is ``fsync``-ed and renamed over
    ``path`` with :func:`os.replace`; if the body raises (including ``KeyboardInterrupt``) the
    temporary file is removed and ``path`` is left as it was. Missing parent folders are
    created.

    Raises
    ------
    OutputFileError
        The folder cannot be created or written, or writing/renaming failed (``OSError``).
    """
    target = Path(path)
    check_writable(target, what=what)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(
            dir=target.parent, prefix=f".{target.name}.", suffix=".tmp" + target.suffix
        )
        os.close(fd)
    except OSError as exc:
        raise OutputFileError(f"Cannot write the {what} {str(target)!r}: {exc}.") from None
    tmp = Path(name)
    done = False
    try:
        yield tmp
        _fsync_file(tmp)
        os.chmod(tmp, _mode_for(target))  # mkstemp makes 0600; keep the usual permissions
        os.replace(tmp, target)
        done = True
    except OSError as exc:
        if isinstance(exc, OutputFileError):
            raise
        raise OutputFileError(
            f"Cannot write the {what} {str(target)!r}: {exc.strerror or exc}. The previous "
            "file (if any) is unchanged."
        ) from None
    finally:
        if not done:
            with contextlib.suppress(OSError):
                tmp.unlink()
    _fsync_dir(target.parent)


def _mode_for(target: Path) -> int:
    """Permissions of the file being replaced, or ``0o666`` minus the umask for a new file."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        return 0o666 & ~_UMASK


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system allows fsync on a folder
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", *, what: str = "output file") -> Iterator[IO]:
    """Open a temporary file for writing that atomically replaces ``path`` on success."""
    with atomic_path(path, what=what) as tmp:
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_bytes(path: str | Path, data: bytes, *, what: str = "output file") -> Path:
    """Write ``data`` to ``path`` atomically; return the path."""
    with atomic_open(path, "wb", what=what) as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | Path, text: str, *, what: str = "output file") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return the path."""
    return write_bytes(path, text.encode("utf-8"), what=what)


def write_with(
    path: str | Path, writer: Callable[[Path], Any], *, what: str = "output file"
) -> Path:
    """Call ``writer(tmp_path)`` (a writer taking a path); then replace ``path`` atomically."""
    with atomic_path(path, what=what) as tmp:
        writer(tmp)
    return Path(path)


# --------------------------------------------------------------------------------------------
# Strict JSON
# --------------------------------------------------------------------------------------------


def find_nonfinite(obj: Any, where: str = "$") -> str | None:
    """Path (``$.a[3].b``) of the first NaN/infinite float in a JSON-like object, else None."""
    stack: list[tuple[Any, str]] = [(obj, where)]
    while stack:
        o, w = stack.pop()
        if isinstance(o, float):
            if not math.isfinite(o):
                return w
        elif isinstance(o, dict):
            stack.extend((v, f"{w}.{k}") for k, v in reversed(list(o.items())))
        elif isinstance(o, (list, tuple)):
            stack.extend((v, f"{w}[{i}]") for i, v in reversed(list(enumerate(o))))
    return None


def nonfinite_to_null(obj: Any) -> Any:
    """A copy of a JSON-like object with every NaN/infinite float replaced by ``None``.

    For reports whose producers use NaN for "not known" (e.g. the registration report's
    ``overlap_m`` without a plan, errors of stations without a true pose): there ``null``
    means "not known / not defined", as documented in the README.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: nonfinite_to_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [nonfinite_to_null(v) for v in obj]
    return obj


def dumps_json(obj: Any, *, indent: int | None = 1, what: str = "output") -> str:
    """Strict JSON text (``allow_nan=False``) with a trailing newline.

    Raises
    ------
    OutputFileError
        A value is NaN or infinite (the message names it); nothing has been written.
    """
    try:
        return json.dumps(obj, indent=indent, allow_nan=False) + "\n"
    except ValueError:
        bad = find_nonfinite(obj) or "a value"
        raise OutputFileError(
            f"The {what} holds a non-finite number at {bad}; strict JSON cannot represent it. "
            "This is a bug in the planner: please report it."
        ) from None


def write_json(path: str | Path, obj: Any, *, what: str = "output file") -> Path:
    """Strict JSON (see :func:`dumps_json`) written atomically to ``path``."""
    return write_text(path, dumps_json(obj, what=what), what=what)


# --------------------------------------------------------------------------------------------
# Bounded input
# --------------------------------------------------------------------------------------------


def _open_any(path: Path) -> BinaryIO:
    lower = path.name.lower()
    with open(path, "rb") as fh:
        magic = fh.read(3)
    if lower.endswith(".gz") or magic[:2] == b"\x1f\x8b":
        return cast(BinaryIO, gzip.open(path, "rb"))
    if lower.endswith(".bz2") or magic == b"BZh":
        return cast(BinaryIO, bz2.open(path, "rb"))
    return open(path, "rb")


def too_large_error(path: Path, max_bytes: int, what: str) -> InputTooLargeError:
    """The error for an input above the byte limit (says how to crop it or raise the limit)."""
    size = f"{max_bytes / 2**20:,.0f} MiB" if max_bytes >= 2**20 else f"{max_bytes:,} bytes"
    return InputTooLargeError(
        f"The {what} {str(path)!r} holds more than {size} once decompressed (the input "
        "limit); crop it (e.g. `osmium extract`) or raise the limit (CLI --max-input-mb)."
    )


def _chunks(path: Path, max_bytes: int, what: str) -> Iterator[bytes]:
    if not path.exists():
        raise InputNotFoundError(f"The {what} {str(path)!r} does not exist. Check the path.")
    if not path.is_file():
        raise InputFileError(f"The {what} {str(path)!r} is not a file.")
    total = 0
    try:
        with _open_any(path) as fh:
            while chunk := fh.read(CHUNK_BYTES):
                total += len(chunk)
                if total > max_bytes:
                    raise too_large_error(path, max_bytes, what)
                yield chunk
    except (OSError, EOFError, ValueError) as exc:
        if isinstance(exc, InputFileError):
            raise
        raise InputFileError(
            f"Cannot read the {what} {str(path)!r}: {exc}. Is it complete (not truncated)?"
        ) from None


def read_limited(
    path: str | Path, *, max_bytes: int = MAX_INPUT_BYTES, what: str = "input file"
) -> bytes:
    """The bytes of a plain, gzip or bzip2 file, refused past ``max_bytes`` inflated bytes.

    Raises
    ------
    InputNotFoundError, InputFileError, InputTooLargeError
    """
    return b"".join(_chunks(Path(path), check_max_bytes(max_bytes), what))


def inflate_to_file(
    path: str | Path, dest: str | Path, *, max_bytes: int = MAX_INPUT_BYTES, what: str = "input"
) -> Path:
    """Decompress ``path`` into ``dest`` in chunks, stopping past ``max_bytes`` (then removed)."""
    dest = Path(dest)
    try:
        with open(dest, "wb") as out:
            for chunk in _chunks(Path(path), check_max_bytes(max_bytes), what):
                out.write(chunk)
    except BaseException:
        with contextlib.suppress(OSError):
            dest.unlink()
        raise
    return dest


def check_max_bytes(max_bytes: Any) -> int:
    """Validate an input byte limit (a positive number of bytes)."""
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, float)):
        raise ParameterError(f"max_input_bytes must be a number of bytes, got {max_bytes!r}.")
    if not math.isfinite(max_bytes) or max_bytes < 1:
        raise ParameterError(f"max_input_bytes must be >= 1 byte, got {max_bytes!r}.")
    return int(max_bytes)
