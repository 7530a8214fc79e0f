"""Where the commands write, and how: a user's files are never lost.

One rule for every command that writes (DESIGN.md):

- a directory that does not exist is created; an existing empty directory is used;
- an existing directory holding an earlier output of this program (its manifest says which
  files it wrote, with their SHA-256) is updated: only those files are replaced or removed,
  and only while they are as the program left them; anything else in it stays as it is;
- any other non-empty directory, a file where a directory should be, or a name of the new
  output that is taken by a file the program did not write, is refused;
- results are written to a staging directory first and moved into place only once complete,
  with SIGINT and SIGTERM held off while they move, so an output appears whole or not at all.

A single-file output (`output_file`) goes to a temporary file in its own directory and is
renamed into place; an existing file there is replaced only if the caller recognises it as its
own kind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from frontend.errors import AcousticSlamError

#: The manifest of an output directory: which files this program wrote there.
MANIFEST = ".acoustic-slam-output.json"
#: Staging directories and partial files carry these prefixes; an output directory may hold a
#: stale one left by a killed run, which counts as neither the user's nor a result.
STAGING_PREFIX = ".acoustic-slam-staging-"
PARTIAL_PREFIX = ".acoustic-slam-partial-"
PROGRAM = "acoustic-slam"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _ours_in_progress(name: str) -> bool:
    return name.startswith((STAGING_PREFIX, PARTIAL_PREFIX))


def read_manifest(directory: Path) -> dict[str, list[str]] | None:
    """The files (name -> accepted SHA-256 digests) an earlier output in `directory` wrote, or
    None when the directory holds no manifest of this program."""
    path = directory / MANIFEST
    if not path.is_file() or path.is_symlink():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    files = manifest.get("files") if isinstance(manifest, dict) and manifest.get("program") == PROGRAM else None
    if not isinstance(files, dict) or not all(isinstance(v, list) for v in files.values()):
        return None
    return {str(name): [str(d) for d in digests] for name, digests in files.items()}


def _write_manifest(directory: Path, files: dict[str, list[str]], command: str) -> None:
    partial = directory / f"{PARTIAL_PREFIX}{MANIFEST}"
    partial.write_text(json.dumps({"program": PROGRAM, "command": command, "files": files}, indent=1, sort_keys=True))
    os.replace(partial, directory / MANIFEST)


def _unchanged(path: Path, digests: list[str]) -> bool:
    """Whether `path` is still a regular file with one of the contents the program wrote."""
    return path.is_file() and not path.is_symlink() and _sha256(path) in digests


def _check_earlier_output(out: Path) -> dict[str, list[str]]:
    """The manifest of an existing directory that may be written into; refuses anything else."""
    if not out.is_dir():
        raise AcousticSlamError(f"--out {out} exists and is not a directory: choose a new or empty directory")
    entries = [entry.name for entry in out.iterdir() if not _ours_in_progress(entry.name)]
    if not entries:
        return {}
    manifest = read_manifest(out)
    if manifest is None:
        shown = ", ".join(sorted(entries)[:3]) + (", ..." if len(entries) > 3 else "")
        raise AcousticSlamError(
            f"--out {out} is not empty and holds no earlier output of {PROGRAM} ({shown}): "
            "choose a new or empty directory; nothing was touched"
        )
    for name, digests in manifest.items():
        path = out / name
        if (path.exists() or path.is_symlink()) and not _unchanged(path, digests):
            raise AcousticSlamError(
                f"{path} was changed since {PROGRAM} wrote it: move it away or choose another --out; nothing was touched"
            )
    return manifest


def _nearest_existing(path: Path) -> Path:
    for ancestor in [path, *path.parents]:
        if ancestor.exists():
            return ancestor
    return Path(".")


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held off until the block ends (main thread only), so a move of
    finished files into place is never cut in two; a signal that came meanwhile is then
    delivered."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {sig: signal.signal(sig, lambda number, frame: received.append(number)) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for number in received[:1]:
            signal.raise_signal(number)


def _commit_into(staging: Path, out: Path, earlier: dict[str, list[str]], command: str) -> None:
    """Move the staged files into an existing directory: the manifest first accepts both the
    earlier and the new contents (so an interruption leaves a directory the next run still
    recognises), then the files are swapped, stale ones of the earlier output removed, and the
    manifest written for the new output alone."""
    new = {entry.name: [_sha256(entry)] for entry in staging.iterdir()}
    for name in new:
        target = out / name
        if (target.exists() or target.is_symlink()) and name not in earlier:
            raise AcousticSlamError(
                f"{target} is in the way and was not written by {PROGRAM}: move it or choose another --out; nothing was written"
            )
    merged = {name: earlier.get(name, []) + new.get(name, []) for name in {*earlier, *new}}
    _write_manifest(out, merged, command)
    for name in new:
        os.replace(staging / name, out / name)
    for name in set(earlier) - set(new):
        stale = out / name
        if _unchanged(stale, earlier[name]):
            stale.unlink()
    _write_manifest(out, new, command)


@contextmanager
def output_directory(out: Path, command: str) -> Iterator[Path]:
    """A staging directory for the output `out`: write every result into it; when the block
    ends normally the results take their places in `out` together, and when it raises (or is
    interrupted) nothing of them remains.

    The checks come first, so a refused `--out` costs no work: `out` must be new, empty, or an
    earlier output of this program (see the module's rules).

    Parameters
    ----------
    out : Path
        The output directory the user asked for.
    command : str
        The sub-command writing it, recorded in the manifest.

    Yields
    ------
    Path
        The staging directory (on the same file system as `out`).

    Raises
    ------
    AcousticSlamError
        For any `out` the rules refuse, and for a place that cannot be written (read-only,
        under a file, a full disk), with nothing left behind.
    """
    out = Path(out)
    exists = out.exists() or out.is_symlink()
    earlier = _check_earlier_output(out) if exists else {}
    home = out if exists else _nearest_existing(out.parent)
    if not home.is_dir():
        raise AcousticSlamError(f"cannot create --out {out}: {home} is a file, not a directory")
    try:
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=home))
    except OSError as exc:
        raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc} in {home}") from None
    try:
        yield staging
        with signals_deferred():
            try:
                if exists:
                    _commit_into(staging, out, earlier, command)
                    staging.rmdir()
                else:
                    out.parent.mkdir(parents=True, exist_ok=True)
                    _write_manifest(staging, {e.name: [_sha256(e)] for e in staging.iterdir()}, command)
                    staging.chmod(0o777 & ~_umask())
                    staging.rename(out)
            except OSError as exc:
                raise AcousticSlamError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if not exists:
            _remove_created_parents(out.parent, home)
        raise


def _remove_created_parents(directory: Path, home: Path) -> None:
    """Remove the empty directories between `home` (which existed) and `directory` that a
    failed commit may have created."""
    while directory != home and directory.is_dir() and not any(directory.iterdir()):
        directory.rmdir()
        directory = directory.parent


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def output_file(path: Path, is_ours: Callable[[Path], bool], kind: str) -> Iterator[Path]:
    """A temporary file beside `path` to write a single-file output into; renamed to `path`
    when the block ends normally, removed when it raises.

    Parameters
    ----------
    path : Path
        Where the file goes.
    is_ours : callable
        Tells an existing file at `path` that this program wrote (of this kind), which may be
        replaced; any other file there is refused.
    kind : str
        What the file is, for the messages ("SOFA dataset").
    """
    path = Path(path)
    if path.is_dir():
        raise AcousticSlamError(f"--out {path} is a directory: give the path of a {kind} file")
    if (path.exists() or path.is_symlink()) and not (path.is_file() and not path.is_symlink() and is_ours(path)):
        raise AcousticSlamError(f"{path} exists and is not a {kind} written by {PROGRAM}: choose another path; nothing was touched")
    home = _nearest_existing(path.parent)
    if not home.is_dir():
        raise AcousticSlamError(f"cannot create {path}: {home} is a file, not a directory")
    created = not path.parent.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(prefix=PARTIAL_PREFIX, suffix=path.suffix, dir=path.parent)
        os.close(handle)
    except OSError as exc:
        if created:
            _remove_created_parents(path.parent, home)
        raise AcousticSlamError(f"cannot write {path}: {exc.strerror or exc}") from None
    partial = Path(name)
    try:
        yield partial
        with signals_deferred():
            os.chmod(partial, 0o666 & ~_umask())
            os.replace(partial, path)
    except BaseException as exc:
        partial.unlink(missing_ok=True)
        if created:
            _remove_created_parents(path.parent, home)
        if isinstance(exc, OSError):
            raise AcousticSlamError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
