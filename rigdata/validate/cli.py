"""The validation command: ``python -m rigdata.validate DIR [--full]`` checks a recorded or testbed dataset
folder and prints "DIR: valid, N sequences, T frames" (exit status 0) or every problem found (exit status 1)."""
from __future__ import annotations

import argparse

from ..storage import DatasetError
from .folder import validate_folder

__all__ = ["main"]


def main(argv=None) -> int:
    """``python -m rigdata.validate DIR [--full]``: check a recorded (or testbed) dataset folder, print the result."""
    p = argparse.ArgumentParser(prog="python -m rigdata.validate", description=main.__doc__)
    p.add_argument("folder")
    p.add_argument("--full", action="store_true", help="decode every image and read every array")
    a = p.parse_args(argv)
    try:
        n_seq, n = validate_folder(a.folder, "full" if a.full else True)
    except DatasetError as e:
        print(e)
        return 1
    print(f"{a.folder}: valid, {n_seq} sequences, {n} frames")
    return 0
