"""Checkpoints and data files: numpy archives without pickle, a SHA-256 manifest, atomic writes."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def config_hash(payload: Any) -> str:
    """A short content hash of a JSON-able value (keys sorted): run identity, cache keys, scenario hashes."""
    text = json.dumps(payload, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class IntegrityError(ValueError):
    """A file is missing or its content does not match the hash it was recorded with."""


def sha256_file(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def manifest_path(path: str | os.PathLike) -> Path:
    return Path(f"{path}.json")


def save_arrays(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict[str, Any],
                compressed: bool = False) -> str:
    """Write `path` (.npz, deflated if `compressed`) and its manifest `path.json`; returns the archive's
    SHA-256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as handle:
            write = np.savez_compressed if compressed else np.savez
            write(handle, **{k: np.asarray(v) for k, v in arrays.items()})
    except BaseException:
        tmp.unlink(missing_ok=True)  # nothing half-written left behind
        raise
    digest = sha256_file(tmp)
    manifest = manifest_path(path)
    tmp_manifest = manifest.with_name(manifest.name + ".tmp")
    tmp_manifest.write_text(json.dumps({"sha256": digest, "meta": meta}, sort_keys=True, indent=1))
    os.replace(tmp, path)
    os.replace(tmp_manifest, manifest)
    return digest


def recorded_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 a file's manifest records (what `verify` compares the file with)."""
    return json.loads(manifest_path(path).read_text())["sha256"]


def verify(path: str | os.PathLike) -> None:
    """Raise IntegrityError naming the path and both hashes unless the file matches its manifest."""
    path = Path(path)
    if not path.is_file() or not manifest_path(path).is_file():
        raise IntegrityError(f"{path}: missing (or its manifest {manifest_path(path).name} is)")
    expected, found = recorded_sha256(path), sha256_file(path)
    if found != expected:
        raise IntegrityError(f"{path}: corrupted, expected sha256 {expected}, found {found}")


def intact_or_aside(path: str | os.PathLike, log: Callable[[str], None], then: str) -> bool:
    """Whether a cached file matches its manifest; one that does not is said in one line (the file and
    both hashes), moved aside to `<name>.corrupt` and False returned, so that the caller rebuilds it."""
    try:
        verify(path)
        return True
    except (IntegrityError, ValueError, OSError) as error:
        aside = Path(f"{path}.corrupt")
        Path(path).replace(aside)
        log(f"{error}; moved aside to {aside.name}, {then}")
        return False


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata recorded with a file (from its manifest, without reading the archive)."""
    return json.loads(manifest_path(path).read_text())["meta"]


def load_arrays(path: str | os.PathLike, expected_sha256: str | None = None
                ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read what `save_arrays` wrote, refusing a missing file or one whose hash differs."""
    path = Path(path)
    manifest = manifest_path(path)
    if not path.is_file() or not manifest.is_file():
        raise IntegrityError(f"{path}: missing (or its manifest {manifest.name} is)")
    recorded = json.loads(manifest.read_text())
    expected = expected_sha256 or recorded["sha256"]
    found = sha256_file(path)  # the same check as `verify`, with an expected hash of the caller's
    if found != expected:
        raise IntegrityError(f"{path}: corrupted, expected sha256 {expected}, found {found}")
    with np.load(path, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    return arrays, recorded["meta"]
