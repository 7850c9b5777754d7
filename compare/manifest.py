"""Run manifest: arguments, seeds, dataset hash, git commit, package versions, timings (written as JSON)."""
from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from tqdm.auto import tqdm

from rigdata.json_values import json_values

PACKAGES = ("softforce", "numpy", "scipy", "casadi", "torch", "opencv-python-headless", "pin", "matplotlib",
            "h5py", "tqdm", "scikit-image", "transformers")


def dataset_hash(path, progress: bool = False) -> str:
    """SHA-256 (hex) over the relative paths and bytes of every file in a dataset folder (lock files skipped)."""
    root = Path(path)
    if not root.is_dir():
        raise ValueError(f"dataset path {root} is not a folder")
    files = sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith("."))
    h = hashlib.sha256()
    for p in tqdm(files, desc="dataset hash", leave=False, disable=not progress):
        h.update(str(p.relative_to(root)).encode() + b"\0")
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def git_state(repo=None) -> dict:
    """{"commit": HEAD sha or None, "dirty": bool or None} of the repository holding this package."""
    repo = Path(repo) if repo is not None else Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                                capture_output=True, text=True, timeout=10, check=True).stdout
        return {"commit": commit, "dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def package_versions() -> dict:
    """Installed versions of the project's dependencies {name: version or None}."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def build_manifest(args: dict, dataset: dict, methods: dict, timings: dict, records: dict, seed: int,
                   prog: str = "compare.run") -> dict:
    """The manifest dict of one run of module ``prog`` (JSON-serialisable)."""
    return json_values({
        "command": " ".join([Path(sys.executable).name, "-m", prog] + sys.argv[1:]),
        "arguments": args, "seeds": {"run": seed, "torch": seed, "calibration_subsample": seed},
        "dataset": dataset, "git": git_state(), "packages": package_versions(),
        "python": sys.version.split()[0], "platform": platform.platform(), "cpu_count": _cpus(),
        "started": timings.get("started"), "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "timings_s": timings, "methods": methods, "records": records})


def _cpus():
    import os
    return os.cpu_count()


def write_manifest(path, manifest: dict) -> Path:
    """Write the manifest as indented JSON; returns the path."""
    path = Path(path)
    path.write_text(json.dumps(manifest, indent=2, sort_keys=False, allow_nan=False) + "\n")
    return path
