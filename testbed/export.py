"""Export any dataset (testbed HDF5 or recorded folder) to the recorded layout, in any supported encoding.

::

    python -m testbed.export --data SRC --out DIR [--depth-encoding ENC] [--mask true|noisy|none]
                             [--mask-encoding 255|01|label|colour] [--relative-from auto|dataset|model]
                             [--no-tension] [--no-centreline] [--sequences a,b] [--seed S]

``--depth-encoding`` (``--depth`` is its older name): ``metric`` (float .npy metres, default), ``metric-png`` (16-bit millimetres), ``relative8`` /
``relative16`` (8- / 16-bit PNG of relative inverse depth, min-max normalised per frame), ``relative-npy``
(float .npy, as the source holds it) or ``none``. A relative export writes the source's own monocular
relative depth (the testbed's DPT-like ``depth_relative``) where it has one, else — or always with
``--relative-from model`` — testbed.monodepth's depth-network model of its metric depth. ``--mask noisy``
writes the testbed's FCN-like estimated masks instead of the true ones. The command prints what it wrote;
the same goes into ``DIR/export.json``, and ``calibration.json`` declares ``depth_kind`` and ``mask_label``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import rigdata
from rigdata import DatasetError, load_dataset
from rigdata.encodings import DEPTH_ENCODINGS, MASK_ENCODINGS

from .monodepth import MonocularDepthModel

__all__ = ["export", "write_recorded", "monodepth_model", "main"]


def monodepth_model(seed: int = 0):
    """The testbed's depth-network model under ``seed`` as rigdata.write_recorded's ``relative_model``:
    (sequence name, height, width) -> MonocularDepthModel of that sequence."""
    def model(name: str, height: int, width: int) -> MonocularDepthModel:
        return MonocularDepthModel.for_sequence(seed, name, height, width)
    model.description = f"testbed.monodepth.MonocularDepthModel of the metric depth (seed {seed})"
    return model


def write_recorded(ds, out, *args, seed: int = 0, **kw):
    """rigdata.write_recorded(ds, out, ...) -> out, with the testbed's depth-network model (``seed``) where a
    relative depth encoding needs a model of the metric depth."""
    kw.setdefault("relative_model", monodepth_model(seed))
    return rigdata.write_recorded(ds, out, *args, **kw)


def export(src, out, **kw) -> dict:
    """Export the dataset at ``src`` to a new recorded folder ``out`` (:func:`write_recorded`'s keywords);
    returns what was written (``out/export.json``)."""
    ds = load_dataset(src)
    path = write_recorded(ds, out, **kw)
    return json.loads((Path(path) / "export.json").read_text())


def _parser() -> argparse.ArgumentParser:
    """The command line's argument parser."""
    ap = argparse.ArgumentParser(prog="python -m testbed.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="source dataset folder (testbed or recorded)")
    ap.add_argument("--out", required=True, help="new (or empty) output folder")
    ap.add_argument("--depth-encoding", "--depth", dest="depth", default="metric",
                    choices=DEPTH_ENCODINGS + ("none",),
                    help="how depth is written (default metric: float metres; none: no depth; --depth is the older "
                         "name of this option)")
    ap.add_argument("--mask", default="true", choices=("true", "noisy", "none"),
                    help="which masks: true (default), noisy (the testbed's FCN-like estimated masks) or none")
    ap.add_argument("--mask-encoding", default="255", choices=MASK_ENCODINGS,
                    help="segment image: 255 (rod = 255; default), 01 (rod = 1), label (rod = label 3), colour (RGB)")
    ap.add_argument("--relative-from", default="auto", choices=("auto", "dataset", "model"),
                    help="relative depth: the source's own (dataset), the depth-network model of its metric "
                         "depth (model), or the source's own where it has one (auto; default)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the depth-network model (default 0)")
    ap.add_argument("--sequences", default=None, help="comma-separated sequence names (default: all)")
    ap.add_argument("--no-tension", action="store_true", help="leave out the ground-truth tensions (default: "
                    "written)")
    ap.add_argument("--no-centreline", action="store_true", help="leave out the ground-truth centrelines (default: "
                    "written)")
    return ap


def main(argv=None) -> int:
    """Command line (module docstring); exit status 0, or 2 with the reason on bad input."""
    a = _parser().parse_args(argv)
    try:
        rep = export(a.data, a.out, names=a.sequences.split(",") if a.sequences else None, depth=a.depth,
                     mask=a.mask, mask_encoding=a.mask_encoding, relative_from=a.relative_from, seed=a.seed,
                     with_tension=not a.no_tension, with_centreline=not a.no_centreline)
    except (ValueError, KeyError, DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(a.out, rep)))
    return 0


def summary_lines(out, rep: dict) -> list:
    """The lines the command prints about an export: folder ``out`` and what export() returned."""
    d, m = rep["depth"], rep["mask"]
    yes = {k: "yes" if rep[k] else "no" for k in ("tension", "centreline")}
    return [f"{out}: {rep['sequences']} sequences, {rep['frames']} frames",
            f"  depth: {d['encoding']} (depth_kind {d['depth_kind']}) from {d['source']}",
            f"  mask:  {m['encoding']} (mask_label {m['mask_label']}) from {m['source']}",
            f"  ground truth: tension {yes['tension']}, centreline {yes['centreline']}"]


if __name__ == "__main__":
    raise SystemExit(main())
