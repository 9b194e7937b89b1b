"""Artefact plumbing shared by every schema: atomic writes, provenance, schema checks.

Every artefact file is HDF5 with root attributes ``schema``, ``schema_version``,
``config_sha256``, ``inputs`` (JSON: input name -> sha256 of that file), ``gnnnav_version``
and ``numpy_simd`` (numpy's SIMD dispatch). Writes go to a temporary file in the target folder
and are renamed into place, so a crash or a bad input never leaves a half-written file.
The layouts are documented in the module of each schema.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from stages.errors import GnnnavError

_UMASK = os.umask(0)
os.umask(_UMASK)


def _publish(tmp: str, path: Path) -> None:
    """Rename a finished temporary file onto ``path`` with ordinary permissions (mkstemp makes 0600)."""
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, path)


try:
    from importlib.metadata import version as _pkg_version

    GNNNAV_VERSION = _pkg_version("gnnnav")
except Exception:  # running from a source tree that was never installed
    GNNNAV_VERSION = "0+unknown"


def numpy_simd() -> str:
    """numpy's SIMD dispatch targets in force in this process, e.g. ``X86_V3`` (``stages/__init__.py``
    pins it): float64 exp, log, tan, ... differ in the last bit between targets, so artefacts are
    identical across machines only under the same one."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return " ".join(t for t in __cpu_dispatch__ if __cpu_features__.get(t)) or "baseline"


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    regenerate: str  # the command a user runs to rebuild such a file




def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_made_from(artefact, recorded, **given) -> None:
    """Refuse each ``given`` input (name=path; None skipped) of ``artefact`` whose sha256 is not the one
    ``artefact`` recorded for that name (``recorded``: its ``inputs`` attribute, JSON text or decoded):
    maps with the same ids but other obstacles would otherwise give a wrong figure or a failure deep
    inside a stage. A name ``artefact`` recorded no hash for is taken on trust."""
    if isinstance(recorded, str):
        try:
            recorded = json.loads(recorded)
        except json.JSONDecodeError:
            recorded = None
    for name, path in given.items():
        want = recorded.get(name) if isinstance(recorded, dict) else None
        if path is not None and want and sha256_file(path) != want:
            raise GnnnavError(f"{path}: not the {name} file {artefact} was made from (its sha256 differs from the one "
                              f"{artefact} recorded); pass the {name} that run used")


def sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def pack_rings(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate rings into (V, 2) vertices and (K+1,) offsets."""
    lengths = [len(r) for r in rings]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    verts = np.concatenate(rings).astype(np.float64) if rings else np.zeros((0, 2))
    return verts.reshape(-1, 2), offsets


def unpack_rings(verts: np.ndarray, offsets: np.ndarray, where: str) -> list[np.ndarray]:
    if verts.ndim != 2 or verts.shape[1] != 2:
        raise GnnnavError(f"{where}: vertices must have shape (V, 2), got {verts.shape}")
    if offsets.ndim != 1 or len(offsets) < 1 or offsets[0] != 0 or offsets[-1] != len(verts):
        raise GnnnavError(f"{where}: offsets must start at 0 and end at {len(verts)} (the vertex count)")
    if np.any(np.diff(offsets) < 0):
        raise GnnnavError(f"{where}: offsets must be non-decreasing")
    return [np.ascontiguousarray(verts[a:b], dtype=np.float64) for a, b in zip(offsets[:-1], offsets[1:])]


def max_array_bytes() -> int:
    """The largest array a reader loads (GNNNAV_MAX_ARRAY_GB, default 4): a file declaring more is refused
    before anything is allocated."""
    return int(float(os.environ.get("GNNNAV_MAX_ARRAY_GB", "4")) * 2**30)


def read_array(group, name: str, where: str) -> np.ndarray:
    """Dataset ``name`` of an HDF5 group, its declared size checked against ``max_array_bytes`` first."""
    ds = group[name]
    size = int(np.prod(ds.shape, dtype=np.float64)) * ds.dtype.itemsize
    if size > max_array_bytes():
        raise GnnnavError(f"{where}/{name}: declares shape {ds.shape} ({size / 2**30:.1f} GiB), above the "
                          f"{max_array_bytes() / 2**30:g} GiB limit for one array; set GNNNAV_MAX_ARRAY_GB to read it")
    return ds[()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temps(path: Path) -> list[Path]:
    """Remove the temporary files of ``path`` left by writers that no longer run (killed before their
    rename); a temp's name carries its writer's pid, so a live writer's file is kept. Returns what went."""
    gone = []
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink(missing_ok=True)
            gone.append(tmp)
    return gone


@contextmanager
def staged_dir(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary folder beside ``path``, swapped in for it as a whole when the block succeeds (the old
    folder is then removed) and removed when it fails: a reader finds the old run's files or the new
    run's, never a mix. The temp folders follow ``staged_file``'s naming, so dead writers' are removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_UMASK)
        if path.exists():
            old = tmp.with_name(tmp.name[:-len(".tmp")] + "-old.tmp")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def staged_file(path: str | os.PathLike) -> Iterator[str]:
    """A temporary file beside ``path``, renamed onto it when the block succeeds and removed when it fails.

    The temp is ``.NAME.PID.XXXX.tmp``; temps of earlier writers of ``path`` that died are removed first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        _publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class OutputLock:
    """An exclusive lock on an output path (``fcntl.flock`` on ``.NAME.lock`` beside it), so a second
    process writing the same output is refused instead of racing. ``release`` removes the lock file;
    a process that dies leaves it unlocked (the kernel drops the flock), and the next writer takes it."""

    def __init__(self, path: str | os.PathLike):
        import fcntl

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.lock_path = path.parent / f".{path.name}.lock"
        while True:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise GnnnavError(f"{path}: another gnnnav process (pid {holder}) is writing it; wait for it to end "
                                  "or choose another --out") from None
            try:  # locked the file a releasing writer had just removed? then take the new one
                if os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        self.fd = fd
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())

    def release(self) -> None:
        if self.fd is not None:
            os.unlink(self.lock_path)  # before the unlock: a waiting writer then finds the file gone and retries
            os.close(self.fd)
            self.fd = None


@contextmanager
def atomic_h5(path: str | os.PathLike, schema: Schema, config_sha256: str, inputs: dict[str, str],
              input_sha256: dict[str, str] | None = None) -> Iterator:
    """Open a temporary HDF5 file with the provenance stamped; rename it onto ``path`` on success.

    ``inputs`` maps an input name to the path of that file, whose sha256 is
    recorded; ``input_sha256`` passes hashes on unchanged (a merge of shards).
    """
    import h5py

    with staged_file(path) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        f.attrs["schema"] = schema.name
        f.attrs["schema_version"] = schema.version
        f.attrs["config_sha256"] = config_sha256
        hashes = dict(input_sha256 or {}) | {k: sha256_file(v) for k, v in inputs.items()}
        f.attrs["inputs"] = json.dumps(hashes, sort_keys=True)
        f.attrs["gnnnav_version"] = GNNNAV_VERSION
        f.attrs["numpy_simd"] = numpy_simd()
        yield f


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with staged_file(path) as tmp:
        Path(tmp).write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def open_artefact(path: str | os.PathLike, expected: Schema | None = None):
    """Open an artefact read-only and check its schema; returns an h5py.File.

    Raises GnnnavError for a missing, non-HDF5, truncated or wrong-schema file.
    """
    import h5py

    path = Path(path)
    if not path.exists():
        hint = f" (create it with: {expected.regenerate})" if expected else ""
        raise GnnnavError(f"{path}: no such file{hint}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise GnnnavError(f"{path}: not a readable HDF5 file (corrupt or truncated?): {_first_line(e)}") from None
    name = _attr_str(f, "schema")
    if name is None:
        f.close()
        raise GnnnavError(f"{path}: missing root attribute 'schema'; not a gnnnav artefact")
    if expected is not None:
        if name != expected.name:
            f.close()
            raise GnnnavError(f"{path}: schema is '{name}', expected '{expected.name}' (regenerate with: {expected.regenerate})")
        version = f.attrs.get("schema_version")
        if version is None or int(version) != expected.version:
            f.close()
            raise GnnnavError(
                f"{path}: schema_version is {version}, this gnnnav reads version {expected.version} of "
                f"'{expected.name}' (regenerate with: {expected.regenerate})"
            )
    return f


@contextmanager
def members(path, schema: Schema, group: str):
    """The root attributes and the (name, group) pairs under /``group`` of an artefact; a read
    error inside the block (a truncated file) becomes a one-line GnnnavError."""
    with open_artefact(path, schema) as f:
        if group not in f:
            raise GnnnavError(f"{path}: missing group /{group}")
        try:
            yield {k: _attr_plain(v) for k, v in f.attrs.items()}, f[group].items()
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{path}: corrupt or truncated HDF5 data: {_first_line(e)}") from None


def provenance(f) -> dict:
    """Root attributes of an open artefact, with ``inputs`` decoded."""
    out = {k: _attr_plain(f.attrs[k]) for k in f.attrs}
    if isinstance(out.get("inputs"), str):
        try:
            out["inputs"] = json.loads(out["inputs"])
        except json.JSONDecodeError:
            pass
    return out


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]


def _attr_str(obj, key: str) -> str | None:
    v = obj.attrs.get(key)
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)


def _attr_plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


