"""One place per file format for what the commands read and write (docs/design.md § Hardening).

Reading: :func:`read_json`, :func:`read_result` (an ``evaluate --out`` result),
:func:`check_safetensors` and :func:`check_torch_file` turn a missing, empty, truncated,
non-parsing or wrong-shaped file into one :class:`FileProblem` line that names the file, says
what is wrong and what to do. They read headers, not tensors, so a command checks all its inputs
within a second of its start.

Writing: :func:`check_output_file` and :func:`check_output_dir` prove, before any work, that an
output can be created and written (a probe file is created and removed: permission bits say
nothing for root or on a read-only mount). :func:`save_text` writes atomically and, when the
final write fails anyway, puts the text into a fallback file and says where
(:class:`SavedElsewhere`), so a computed result is never lost to an output error.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
import zipfile
from pathlib import Path
from typing import Any


class FileProblem(ValueError):
    """A file that cannot be used as it is; the message names it and says what to do."""

    def __init__(self, path: Path | str, problem: str, todo: str = "", message: str = "") -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(message or f"{self.path}: {problem}" + (f"; {todo}" if todo else ""))


class SavedElsewhere(OSError):
    """The final write failed; the text was saved in ``fallback`` instead (the message says so)."""

    def __init__(self, path: Path, error: OSError, fallback: Path) -> None:
        self.path, self.fallback = Path(path), Path(fallback)
        super().__init__(
            f"cannot write {path} ({error.strerror or error}); the result was saved in "
            f"{fallback} instead: move it where it belongs"
        )


def _why(e: OSError) -> str:
    return e.strerror or str(e)


# ----------------------------------------------------------------------------- outputs
def _dir_problem(path: Path, create: bool) -> str | None:
    """What keeps the folder ``path`` from taking files (None: nothing; made now if ``create``)."""
    if path.exists() and not path.is_dir():
        return f"{path} is a file, not a folder"
    if not path.exists():
        top = _existing_ancestor(path)
        if not top.is_dir():
            return f"{path} cannot be made: {top} is a file, not a folder"
        if not create:
            path = top
        else:
            try:
                path.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                return f"{path} cannot be made ({_why(e)})"
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=path)
    except OSError as e:
        return f"{path} is not writable ({_why(e)})"
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError:
        pass
    return None


def check_output_dir(path: Path | str, flag: str, create: bool = True) -> Path:
    """Prove that the folder ``path`` (given as ``flag``) can take files: it is a folder or can
    be made one (``create``: it is made now), and a file can be created in it. FileProblem
    otherwise. Returns the path."""
    path = Path(path).expanduser()
    if (problem := _dir_problem(path, create)) is not None:
        raise FileProblem(
            path,
            problem,
            f"choose another {flag}",
            message=f"{flag}: {problem}; choose another {flag}",
        )
    return path


def check_output_file(path: Path | str, flag: str) -> Path:
    """Prove that the file ``path`` (given as ``flag``) can be written through a temporary file
    beside it (its folder is made now if missing). FileProblem otherwise; returns the path."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise FileProblem(
            path,
            "is a folder, not a file",
            message=f"{flag} {path} is a folder, not a file; give a file name to {flag}",
        )
    if (problem := _dir_problem(path.parent, True)) is not None:
        raise FileProblem(
            path,
            problem,
            f"choose another {flag}",
            message=f"{flag} {path} cannot be written: {problem}; choose another {flag}",
        )
    return path


def check_output_folder_beside(path: Path | str, flag: str) -> Path:
    """Prove that the folder ``path`` (given as ``flag``) can be built beside itself and renamed
    into place: it is not a file, and its parent folder takes files (made now if missing)."""
    path = Path(path).expanduser()
    todo = f"choose another {flag}"
    if path.exists() and not path.is_dir():
        raise FileProblem(
            path, "is a file", message=f"{flag} {path} is a file, not a folder; {todo}"
        )
    if (problem := _dir_problem(path.parent, True)) is not None:
        raise FileProblem(
            path, problem, todo, message=f"{flag} {path} cannot be written: {problem}; {todo}"
        )
    return path


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def atomic_write(path: Path, data: bytes) -> None:
    """``data`` into ``path`` through a temporary file beside it and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def save_text(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (parent folders made). If that fails, the text goes
    to a fallback file (the system's temporary folder, else the working folder) and
    SavedElsewhere names it; an OSError only when no fallback could be written either."""
    path = Path(path)
    data = text.encode("utf-8")
    try:
        atomic_write(path, data)
        return path
    except OSError as e:
        error = e
    for folder in (tempfile.gettempdir(), os.getcwd()):
        try:
            fd, name = tempfile.mkstemp(prefix=f"{path.stem}-", suffix=path.suffix, dir=folder)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        except OSError:
            continue
        raise SavedElsewhere(path, error, Path(name))
    raise error


# ----------------------------------------------------------------------------- JSON
_KINDS = {dict: "a JSON object", list: "a JSON list"}


def read_json(path: Path | str, todo: str, kind: type = dict) -> Any:
    """The JSON value in ``path``, which must be of type ``kind`` (dict or list). FileProblem
    (``todo`` says what to do) for a missing, empty, unreadable, truncated or non-JSON file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileProblem(path, "no such file", todo) from None
    except OSError as e:
        raise FileProblem(path, f"cannot be read ({_why(e)})", todo) from None
    if not raw.strip():
        raise FileProblem(path, "is empty", todo)
    try:
        value = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise FileProblem(path, "is not text (not JSON)", todo) from None
    except json.JSONDecodeError as e:
        raise FileProblem(
            path,
            f"is not valid JSON ({e.msg.removesuffix(' at')} at line {e.lineno} column {e.colno})",
            todo,
        ) from None
    if not isinstance(value, kind):
        got = _KINDS.get(type(value), f"a JSON {type(value).__name__}")
        raise FileProblem(path, f"holds {got}, not {_KINDS[kind]}", todo)
    return value


RESULT_CELL_KEYS = ("controller", "task", "force_n", "episodes", "seeds", "per_episode")
"""What every cell of an ``evaluate --out`` result has (and ``report`` reads)."""


def read_result(path: Path | str, todo: str) -> dict:
    """An ``evaluate --out`` result: an object with a ``config`` object and a ``cells`` list of
    objects that each have :data:`RESULT_CELL_KEYS`. FileProblem for anything else."""
    path = Path(path)
    data = read_json(path, todo)
    what = "is not an `evaluate --out` result"
    if not isinstance(data.get("config"), dict):
        raise FileProblem(path, f"{what} (no 'config' object)", todo)
    cells = data.get("cells")
    if not isinstance(cells, list):
        raise FileProblem(path, f"{what} (no 'cells' list)", todo)
    for i, c in enumerate(cells):
        missing = [k for k in RESULT_CELL_KEYS if not isinstance(c, dict) or k not in c]
        if missing:
            raise FileProblem(path, f"{what} (cell {i} lacks {', '.join(missing)})", todo)
    return data


# ----------------------------------------------------------------------------- tensors
def check_safetensors(path: Path | str, todo: str) -> list[str]:
    """Check a ``.safetensors`` file from its header (no tensor is read): present, not empty,
    a JSON header, and exactly the bytes the header's offsets need. Its tensor names."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(8)
            n = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
            header = f.read(n) if 0 <= n <= size - 8 else b""
    except FileNotFoundError:
        raise FileProblem(path, "no such file", todo) from None
    except OSError as e:
        raise FileProblem(path, f"cannot be read ({_why(e)})", todo) from None
    if size == 0:
        raise FileProblem(path, "is empty", todo)
    if n < 0 or len(header) != n or n == 0:
        raise FileProblem(path, f"is truncated ({size} bytes, no complete header)", todo)
    try:
        meta = json.loads(header)
        tensors = {k: v for k, v in meta.items() if k != "__metadata__"}
        end = max((int(v["data_offsets"][1]) for v in tensors.values()), default=0)
    except (ValueError, TypeError, KeyError, IndexError, AttributeError):
        raise FileProblem(
            path, "is not a safetensors file (its header does not parse)", todo
        ) from None
    if 8 + n + end != size:
        short = 8 + n + end > size
        raise FileProblem(
            path,
            f"is {'truncated' if short else 'damaged'} ({size} bytes, its header needs "
            f"{8 + n + end})",
            todo,
        )
    return sorted(tensors)


def check_torch_file(path: Path | str, todo: str) -> None:
    """Check a ``torch.save`` file (a zip archive) without unpickling it: present, not empty,
    a complete archive whose every member has its CRC."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FileProblem(path, "no such file", todo) from None
    if size == 0:
        raise FileProblem(path, "is empty", todo)
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, EOFError, ValueError):
        raise FileProblem(path, f"is truncated or not a torch file ({size} bytes)", todo) from None
    except OSError as e:
        raise FileProblem(path, f"cannot be read ({_why(e)})", todo) from None
    if bad is not None:
        raise FileProblem(path, f"is damaged (member {bad} fails its checksum)", todo)
