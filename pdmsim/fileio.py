"""Safe output and strict input.

Output is written to a temporary file beside the target, then renamed over it, so a crash or
an error half-way leaves the old file (or no file), never a partial one. Inside
:func:`deferred_commits` (the command runs every subcommand in one) the renames wait until
the block ends without an error, so a command that fails late, e.g. writing its summary to
a full disk, leaves no output at all. Output paths are checked first: the folder must exist
(it is not created) and an existing target must be a regular file (not a symlink, folder or
device).
"""
from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from .errors import InputError

MAX_JSON_BYTES = 512 * 2**20  # input files larger than this are refused before parsing
MAX_INT_DIGITS = 4300  # Python's default limit on converting a string to an integer

_pending: list[tuple[Callable[[], None], Callable[[], None]]] | None = None


def check_output_path(path: str | os.PathLike, *, folder: bool = False) -> Path:
    """Refuse an output ``path`` whose folder is missing or that exists as something else.

    An existing target must be a regular file (``folder=False``) or a real directory
    (``folder=True``); a symlink, device node or the other kind is an ``InputError``.
    """
    text = os.fspath(path)
    target = Path(path)
    if not folder and text.endswith(("/", os.sep)):  # Path() would drop the slash
        raise InputError(f"{text}: names a folder, which does not exist; give a file name")
    parent = target.parent
    if not parent.is_dir():
        raise InputError(f"{target}: output folder {str(parent)!r} does not exist")
    try:
        st = os.lstat(target)
    except FileNotFoundError:
        return target
    except OSError as err:
        raise InputError(f"{target}: cannot use as output: {err.strerror or err}") from None
    want = stat.S_ISDIR if folder else stat.S_ISREG
    if stat.S_ISLNK(st.st_mode) or not want(st.st_mode):
        kind = ("a symlink" if stat.S_ISLNK(st.st_mode) else "a folder (directory)" if stat.S_ISDIR(st.st_mode)
                else "a regular file" if stat.S_ISREG(st.st_mode) else "not a regular file")
        raise InputError(f"{target}: refusing to overwrite: it exists and is {kind}")
    return target


@contextlib.contextmanager
def deferred_commits() -> Iterator[None]:
    """Hold back the renames of :func:`atomic_path` until the block ends without an error.

    On an error (or Ctrl-C) every held-back temporary is removed and no target is touched.
    """
    global _pending
    outer, _pending = _pending, []
    mine = _pending
    try:
        yield
    except BaseException:
        _pending = outer
        for _, abort in reversed(mine):
            abort()
        raise
    _pending = outer
    for k, (commit, _) in enumerate(mine):
        try:
            commit()
        except BaseException:
            for _, abort in reversed(mine[k + 1:]):
                abort()
            raise


@contextlib.contextmanager
def immediate_commits() -> Iterator[None]:
    """Inside, :func:`atomic_path` renames at once even within :func:`deferred_commits`: for
    files that are progress a later run resumes from (a training run's periodic checkpoint),
    which must land while the command still runs, not only when it ends."""
    global _pending
    outer, _pending = _pending, None
    try:
        yield
    finally:
        _pending = outer


def defer(commit: Callable[[], None], abort: Callable[[], None]) -> None:
    """Run ``commit`` when the enclosing :func:`deferred_commits` succeeds (now if none), else ``abort``."""
    if _pending is None:
        commit()
    else:
        _pending.append((commit, abort))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path with the same suffix as ``path``; rename it onto ``path`` on success.

    The temporary file is removed if the body raises, so no partial output is left behind.
    """
    target = check_output_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix or ".tmp",
                               dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)

    def abort():
        if tmp_path.exists():
            tmp_path.unlink()

    def commit():
        try:
            check_output_path(target)  # it may have changed kind while we worked
            os.replace(tmp_path, target)
        finally:
            abort()

    try:
        yield tmp_path
        # mkstemp creates 0600; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
    except BaseException:
        abort()
        raise
    defer(commit, abort)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def strict_json(obj, where: str = "output") -> str:
    """``json.dumps`` that refuses NaN and Infinity (strict JSON), naming ``where``."""
    try:
        return json.dumps(obj, allow_nan=False)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    try:
        text = json.dumps(obj, indent=1, allow_nan=False) + "\n"
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    write_text_atomic(path, text)


def check_input_file(path: str | os.PathLike, what: str | None = None) -> Path:
    """Refuse an input that is missing or not a regular file (a folder, FIFO, device, socket)
    before anything opens it: opening a FIFO would wait for a writer. ``what`` (e.g. an
    option) prefixes the message."""
    where = f"{what}: {path}" if what else f"{path}"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{where}: no such file") from None
    except OSError as err:
        raise InputError(f"{where}: cannot read: {err.strerror or err}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{where}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "not a regular file"
        raise InputError(f"{where}: is {kind}; give a regular file")
    return Path(path)


def _refuse_long_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text.lstrip('-'))} digits (more than {MAX_INT_DIGITS})")
    return int(text)


def read_json(path: str | os.PathLike):
    """Parse a JSON file strictly: NaN/Infinity are refused, errors name the file and line.

    Only regular files are opened (``check_input_file``); a binary file (e.g. an .npz),
    an integer of more than ``MAX_INT_DIGITS`` digits and nesting deeper than Python's
    recursion limit are bad input (``InputError``), like malformed JSON.
    """

    def _refuse_constant(name):
        raise InputError(f"{path}: non-finite number {name} is not allowed")

    check_input_file(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with open(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # it changed since the check
                raise InputError(f"{path}: not a regular file")
            data = f.read(MAX_JSON_BYTES + 1)
        if len(data) > MAX_JSON_BYTES:
            raise InputError(f"{path}: larger than the limit of {MAX_JSON_BYTES // 2**20} MiB")
        if b"\0" in data[:8192] or data[:4] == b"PK\x03\x04":
            raise InputError(f"{path}: a binary file (an .npz or other archive?), not a JSON text file")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not UTF-8 text (byte {err.start}): not a JSON file") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read: {err.strerror or err}") from None
    try:
        return json.loads(text, parse_constant=_refuse_constant, parse_int=_refuse_long_int)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: malformed JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply") from None
    except InputError:
        raise
    except ValueError as err:  # an integer too long (_refuse_long_int)
        raise InputError(f"{path}: {err}") from None
