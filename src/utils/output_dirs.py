"""Output folders that never harm their inputs.

Every entry point that writes next to user data goes through this module:

- ``check_output_path(out, inputs)``: before any work, refuse an ``out`` that is
  an input, contains one or lies inside one (paths resolved, symlinks followed),
  an ``out`` below a file (``out=<file>/sub``) and an ``out`` whose nearest
  existing folder cannot be written.
- ``check_output_dir(out, tool, inputs, overwrite)``: the same, and a non-empty
  ``out`` is taken only with ``overwrite`` *and* only when it is a previous
  output of the same tool, recognised by its marker file (a JSON file the tool
  writes, holding ``"written_by": "<tool>"``).
- ``output_directory(out, tool, ...)``: a context manager yielding a temporary
  sibling folder ``.<out name>.<tool>-tmp-<pid>-<random>`` that replaces ``out``
  when the block completes. Temporary folders of killed runs (their pid no
  longer runs) are recognised by that name and removed by the next run.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

MARKER_KEY = "written_by"
TMP_TAG = "-tmp-"
OLD_TAG = "-old-"


class OutputPathError(ValueError):
    """An output path that would harm an input or cannot be written; the message names the key."""


class OutputExistsError(OutputPathError, FileExistsError):
    """``out`` holds something that may not be replaced (a file, a non-empty folder, another tool's output)."""


def _resolved(path: str | os.PathLike) -> Path:
    return Path(os.path.abspath(os.path.expanduser(str(path)))).resolve(strict=False)


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists() or candidate.is_symlink():
            return candidate
    return Path(path.anchor)


def check_output_path(out: str | os.PathLike, inputs: Iterable[str | os.PathLike | None] = (), key: str = "out",
                      folder: bool = True) -> Path:
    """Raise ``OutputPathError`` unless ``out`` can be written without touching ``inputs``; returns ``out`` resolved.

    ``folder``: ``out`` is a folder (else a file, which may not exist yet).
    """
    target = _resolved(out)
    for given in inputs:
        if given is None:
            continue
        source = _resolved(given)
        if target == source:
            raise OutputPathError(f"{key}={out}: is the input {given}; write the result to a new folder")
        if target in source.parents:
            raise OutputPathError(f"{key}={out}: contains the input {given}; write the result to a folder "
                                  "outside it")
        if source in target.parents:
            raise OutputPathError(f"{key}={out}: lies inside the input {given}; inputs are never written into")
    existing = _nearest_existing(target)
    if existing != target and not existing.is_dir():
        raise OutputPathError(f"{key}={out}: {existing} is a file, not a folder, so nothing can be created below it")
    if existing == target:
        if folder and not target.is_dir():
            raise OutputExistsError(f"{key}={out}: exists and is not a folder")
        if not folder and target.is_dir():
            raise OutputPathError(f"{key}={out}: is a folder; expected a file path")
    writable_dir = existing if existing != target else target.parent
    reason = _unwritable(writable_dir)
    if reason:
        raise OutputPathError(f"{key}={out}: cannot write into {writable_dir} ({reason})")
    return target


def _unwritable(folder: Path) -> str | None:
    """Why nothing can be created in ``folder``, or None. A real probe, since ``os.access`` says yes
    to root on a read-only file system."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return "permission denied"
    probe = folder / f".shinyscan-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        probe.mkdir()
    except OSError as err:
        return err.strerror or type(err).__name__
    probe.rmdir()
    return None


def marker_fields(tool: str) -> dict:
    """The entries a tool puts into its marker file, so ``overwrite`` recognises its outputs."""
    return {MARKER_KEY: tool}


def written_by(folder: Path, marker: str) -> str | None:
    """The tool named by ``folder/marker``, or None (no marker, unreadable, foreign)."""
    try:
        data = json.loads((folder / marker).read_text())
    except (OSError, ValueError):
        return None
    return data.get(MARKER_KEY) if isinstance(data, dict) else None


def check_output_dir(out: str | os.PathLike, tool: str, marker: str, inputs: Iterable[str | os.PathLike | None] = (),
                     overwrite: bool = False, key: str = "out") -> Path:
    """``check_output_path`` for a folder, plus the overwrite policy (module docstring); returns ``out`` resolved."""
    target = check_output_path(out, inputs, key=key, folder=True)
    if target.is_dir() and any(target.iterdir()):
        if not overwrite:
            raise OutputExistsError(f"{key}={out}: output folder is not empty (pass overwrite=true to replace a "
                                  f"previous {tool} output)")
        owner = written_by(target, marker)
        if owner != tool:
            found = f"its {marker} says {owner!r}" if owner else f"it has no {marker} written by {tool}"
            raise OutputExistsError(f"{key}={out}: overwrite=true replaces only a previous {tool} output, and {found}; "
                                  "choose another folder")
    return target


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_temporaries(target: Path, tool: str) -> list[Path]:
    """Temporary and half-swapped folders (or files) of ``target`` left by killed ``tool`` runs."""
    stale = []
    for tag in (TMP_TAG, OLD_TAG):
        for path in target.parent.glob(f".{target.name}.{tool}{tag}*"):
            try:
                pid = int(path.name[len(f".{target.name}.{tool}{tag}"):].split("-")[0])
            except ValueError:
                continue
            if not path.is_symlink() and not _pid_alive(pid):
                stale.append(path)
    return stale


def remove_stale_temporaries(target: Path, tool: str) -> list[Path]:
    removed = stale_temporaries(target, tool)
    for path in removed:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return removed


def _sibling(target: Path, tool: str, tag: str) -> Path:
    return target.parent / f".{target.name}.{tool}{tag}{os.getpid()}-{secrets.token_hex(4)}"


def discard_partial(tmp: Path, created: list[Path]) -> None:
    """Remove a failed run's temporary folder and the parent folders it created for it (innermost first)."""
    shutil.rmtree(tmp, ignore_errors=True)
    for parent in reversed(created):
        try:
            parent.rmdir()
        except OSError:
            break


def temporary_sibling(target: Path, tool: str, old: bool = False) -> Path:
    """A fresh (not created) path next to ``target`` for ``tool``'s temporary (or, with ``old``, the
    replaced) folder, named so that :func:`stale_temporaries` recognises it once its process is gone."""
    return _sibling(target, tool, OLD_TAG if old else TMP_TAG)


def temporary_file(target: str | os.PathLike, tool: str) -> Path:
    """A fresh temporary file path next to ``target`` named as ``stale_temporaries`` recognises (created empty);
    stale ones of killed ``tool`` runs are removed first."""
    target = Path(os.path.abspath(target))
    remove_stale_temporaries(target, tool)
    tmp = _sibling(target, tool, TMP_TAG)
    tmp.touch(exist_ok=False)
    return tmp


@contextmanager
def output_directory(out: str | os.PathLike, tool: str, marker: str, inputs: Iterable[str | os.PathLike | None] = (),
                     overwrite: bool = False, key: str = "out") -> Iterator[Path]:
    """Yield a temporary sibling folder that replaces ``out`` once the block completes.

    The block must write ``marker`` (with ``marker_fields(tool)``). The checks of
    ``check_output_dir`` run again here, so a folder that appeared meanwhile is
    still refused; on an exception the temporary folder is removed.
    """
    inputs = list(inputs)
    target = check_output_dir(out, tool, marker, inputs, overwrite, key)
    remove_stale_temporaries(target, tool)
    created = [p for p in reversed(target.parents) if not p.exists()]
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling(target, tool, TMP_TAG)
    tmp.mkdir()
    try:
        yield tmp
        check_output_dir(out, tool, marker, inputs, overwrite, key)
        if target.is_dir() and not any(target.iterdir()):
            target.rmdir()
        if target.exists():
            old = _sibling(target, tool, OLD_TAG)
            os.rename(target, old)
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException:
        discard_partial(tmp, created)
        raise
