"""The embedded default dataset: generated on first use, cached, and shared by `compare` and `make run`.

Cache folder, first that applies: the ``root`` argument, ``$SOFTFORCE_CACHE``, ``~/.cache/softforce``
(if writable), else ``./data`` in the current directory. The dataset lives in
``<cache>/testbed-v<GENERATOR_VERSION>-default-<hash>`` (50 sequences x 35 frames, 160x120, seed 0) or
``...-quick-<hash>`` (10 x 20) or ``...-paper-<hash>`` (the larger profile for users with hours: 250 x 35,
docs/studies.md), where <hash> digests every rig and generation parameter, so a changed default rig never
returns stale data. A lock file serialises concurrent first uses; an interrupted
generation resumes.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
from pathlib import Path

from rigdata.storage import read_json

from .version import GENERATOR_VERSION

__all__ = ["default_dataset", "cache_root", "DEFAULT_CONFIG", "QUICK_CONFIG", "PAPER_CONFIG", "PROFILES"]

DEFAULT_CONFIG = {"n_sequences": 50, "n_frames": 35, "seed": 0}
QUICK_CONFIG = {"n_sequences": 10, "n_frames": 20, "seed": 0}
PAPER_CONFIG = {"n_sequences": 250, "n_frames": 35, "seed": 0}
#: dataset profiles by name: quick (CI), default (make run), paper (>= 200 sequences, hours of compute)
PROFILES = {"quick": QUICK_CONFIG, "default": DEFAULT_CONFIG, "paper": PAPER_CONFIG}


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return True
    except OSError:
        return False


def _config_hash(cfg: dict) -> str:
    """Short digest of everything that determines the default data (rig, sizes, counts, seed, version)."""
    from .rig import default_rig
    text = json.dumps({"rig": default_rig().as_dict(), "cfg": cfg, "version": GENERATOR_VERSION}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def cache_root(root=None) -> Path:
    """The cache folder for default datasets (see the module docstring for the search order)."""
    if root is not None:
        return Path(root)
    env = os.environ.get("SOFTFORCE_CACHE")
    if env:
        return Path(env)
    home = Path.home() / ".cache" / "softforce"
    return home if _writable(home) else Path.cwd() / "data"


def default_dataset(quick: bool = False, root=None, progress: bool = True, profile: str | None = None) -> Path:
    """Path of the default dataset (quick: the small CI variant; ``profile`` one of PROFILES, overriding
    quick), generating it on first use.

    Example
    -------
    >>> import testbed
    >>> ds = testbed.load_dataset(testbed.default_dataset(quick=True))    # doctest: +SKIP
    """
    if profile is None:
        profile = "quick" if quick else "default"
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    cfg = PROFILES[profile]
    base = cache_root(root)
    base.mkdir(parents=True, exist_ok=True)
    path = base / f"testbed-v{GENERATOR_VERSION}-{profile}-{_config_hash(cfg)}"
    meta = path / "meta.json"
    if meta.exists() and read_json(meta).get("complete"):
        return path
    with open(base / f".{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not (meta.exists() and read_json(meta).get("complete")):
                from .generate import generate_dataset
                generate_dataset(path, progress=progress, **cfg)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return path
