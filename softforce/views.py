"""What every method sees: the segmentation and depth backends applied to a dataset's frames.

The pipeline is monocular: a mask from a segmentation network and a metric depth from a
monocular depth network aligned on the rig's known geometry. A run chooses one backend of each
(``--segmentation``, ``--depth``) and every method — physics and networks alike — receives their output in
place of the dataset's ``mask`` and ``depth``. Diagnostic methods may ask for other (e.g. ground-truth)
views; the manifest records which views fed each method.

Segmentation backends (:data:`SEGMENTATION`):
  ``stored``    the estimated mask the dataset holds: the testbed's FCN-like ``mask_noisy``; a recorded
                folder's ``mask/`` images (what the rig's own segmentation produced)
  ``fcn``       shape.fcn trained on the training split's masks (or loaded from ``--fcn-weights``)
  ``classical`` shape.segment_classical (colour threshold + morphology)
  ``oracle``    the testbed's true mask (a recorded folder's masks, taken as given)
  ``auto``      ``stored`` where the dataset holds one, else ``classical``
Depth backends (:data:`DEPTH`):
  ``relative``  the dataset's relative inverse depth ``depth_relative`` (the testbed's DPT-like one; a
                recorded folder's ``depth/`` with ``depth_kind`` "relative_inverse", as stored) aligned to
                metres per frame by shape.align_relative_depth (plate and base anchors)
  ``dpt``       DPT through transformers from ``--dpt-weights``, aligned the same way
  ``oracle``    the dataset's metric depth (the testbed's true depth; a recorded folder's metric ``depth/``)
  ``auto``      ``relative`` where the dataset holds relative depth (the testbed; a recorded folder of
                depth_kind "relative_inverse"), else a recorded folder's metric depth, else ``dpt``
Every method, networks included, is fed the aligned metric depth (the networks do not see the raw values).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

import shape
from .reconstruction import alignment_anchors
from rigdata.dataset import Sequence

SEGMENTATION = ("auto", "stored", "fcn", "classical", "oracle")
DEPTH = ("auto", "relative", "dpt", "oracle")
DESCRIPTIONS = {
    "stored": "the dataset's estimated masks (testbed: FCN-like mask_noisy; recorded: mask/ images)",
    "fcn": "shape.fcn trained on the training split's masks",
    "classical": "shape.segment_classical (colour threshold + morphology)",
    "oracle-mask": "ground-truth masks (recorded: the folder's masks)",
    "relative": "relative inverse depth (testbed DPT-like depth_relative; recorded relative_inverse depth/) "
                "aligned per frame on the plate and base",
    "dpt": "DPT (transformers, local weights) aligned on the plate and base",
    "oracle-depth": "metric depth of the dataset (testbed: ground truth; recorded: the folder's depth/)",
}


@dataclass(frozen=True)
class ViewSpec:
    """A choice of backends: segmentation (SEGMENTATION) and depth (DEPTH) names."""

    segmentation: str = "auto"
    depth: str = "auto"

    def __post_init__(self):
        if self.segmentation not in SEGMENTATION:
            raise ValueError(f"segmentation must be one of {SEGMENTATION}, got {self.segmentation!r}")
        if self.depth not in DEPTH:
            raise ValueError(f"depth must be one of {DEPTH}, got {self.depth!r}")


ORACLE = ViewSpec("oracle", "oracle")


def _is_testbed(meta: dict) -> bool:
    return meta.get("format") != "recorded"


def resolve(spec: ViewSpec, meta: dict, sample: Sequence, dpt_weights=None) -> ViewSpec:
    """The concrete backends of ``spec`` for a dataset (its meta and one sequence): 'auto' replaced."""
    seg, dep = spec.segmentation, spec.depth
    keys = set(sample.keys())
    if seg == "auto":
        seg = "stored" if ("mask_noisy" in keys or (not _is_testbed(meta) and "mask" in keys)) else "classical"
    if dep == "auto":
        if "depth_relative" in keys:
            dep = "relative"
        elif _is_testbed(meta):
            dep = "oracle"
        else:
            dep = "oracle" if "depth" in keys else "dpt"
    if seg == "stored" and not ("mask_noisy" in keys or (not _is_testbed(meta) and "mask" in keys)):
        raise ValueError("--segmentation stored: the dataset holds no estimated masks (testbed mask_noisy or a "
                         "recorded folder's mask/); use fcn or classical")
    if seg == "oracle" and "mask" not in keys:
        raise ValueError("--segmentation oracle: the dataset has no masks")
    if dep == "relative" and "depth_relative" not in keys:
        raise ValueError("--depth relative: the dataset holds no relative depth (testbed depth_relative)")
    if dep == "oracle" and "depth" not in keys:
        if meta.get("depth_kind") == "relative_inverse":
            raise ValueError("needs metric depth (--depth oracle), but the folder's depth is relative inverse depth "
                             "(depth_kind relative_inverse): a metric-depth diagnostic, skipped on this folder")
        raise ValueError("--depth oracle: the dataset has no metric depth frames")
    if dep == "dpt" and dpt_weights is None:
        if spec.depth == "auto":
            why = "--depth auto chose dpt because the folder has no depth/ frames"
        elif meta.get("depth_kind") == "relative_inverse" or "depth_relative" in keys:
            why = "or use the folder's own relative depth with --depth relative"
        elif "depth" in keys:
            why = "or use the folder's own metric depth with --depth oracle"
        else:
            why = "the dataset holds no depth frames of its own"
        raise ValueError(f"--depth dpt needs --dpt-weights DIR (a local DPT folder saved with save_pretrained); {why}")
    return ViewSpec(seg, dep)


def describe(spec: ViewSpec) -> dict:
    """{segmentation, depth}: what each resolved backend is, in words (for the manifest)."""
    return {"segmentation": f"{spec.segmentation}: " + DESCRIPTIONS.get(
        "oracle-mask" if spec.segmentation == "oracle" else spec.segmentation, ""),
        "depth": f"{spec.depth}: " + DESCRIPTIONS.get("oracle-depth" if spec.depth == "oracle" else spec.depth, "")}


class Views:
    """Backend outputs of one ViewSpec for a dataset: per-sequence masks (T,H,W) bool and depths (T,H,W) m.

    Computed once per sequence and kept for the run; ``wrap(seq)`` returns the sequence as methods see it.
    ``seed`` (the run's) seeds the FCN's training and the depth alignment's RANSAC, so that a seeds study
    measures the spread those draws cause too (±0.2 points of the default Cosserat row).
    """

    def __init__(self, spec: ViewSpec, meta: dict, train: list, *, fcn_weights=None, dpt_weights=None,
                 seed: int = 0, progress: bool = False):
        self.meta = meta
        self.spec = resolve(spec, meta, (train or [None])[0], dpt_weights) if train else spec
        self.train, self.seed, self.progress = train, seed, progress
        self.fcn_weights, self.dpt_weights = fcn_weights, dpt_weights
        self._cache: dict = {}
        self._fcn = self._dpt = None
        self.seconds = {"segmentation": 0.0, "depth": 0.0, "frames": 0}
        self.failed_alignments = 0

    @property
    def label(self) -> str:
        return f"{self.spec.segmentation}+{self.spec.depth}"

    def wrap(self, seq: Sequence) -> "ViewedSequence":
        """The sequence with "mask" and "depth" from the backends (other arrays unchanged)."""
        return ViewedSequence(seq, self)

    # --- backends -------------------------------------------------------------------------------------
    def arrays(self, seq: Sequence) -> tuple[np.ndarray, np.ndarray]:
        """(masks (T,H,W) bool, depths (T,H,W) float32 m) of a sequence, computed once."""
        key = getattr(seq, "name", id(seq))
        if key not in self._cache:
            t0 = time.perf_counter()
            masks = self._masks(seq)
            t1 = time.perf_counter()
            depths = self._depths(seq, masks)
            t2 = time.perf_counter()
            self.seconds["segmentation"] += t1 - t0
            self.seconds["depth"] += t2 - t1
            self.seconds["frames"] += len(seq)
            self._cache[key] = (masks, depths)
        return self._cache[key]

    def _masks(self, seq) -> np.ndarray:
        seg = self.spec.segmentation
        if seg == "stored":
            return np.asarray(seq["mask_noisy"] if "mask_noisy" in seq.keys() else seq["mask"], bool)
        if seg == "oracle":
            return np.asarray(seq["mask"], bool)
        rgb = seq["rgb"]
        if seg == "classical":
            return np.stack([shape.segment_classical(im) for im in rgb])
        model = self._fcn_model()
        from shape.fcn import predict_mask
        return np.stack([predict_mask(model, im) for im in rgb])

    def _fcn_model(self):
        if self._fcn is None:
            from shape.fcn import load_fcn, train_fcn
            if self.fcn_weights is not None:
                self._fcn = load_fcn(self.fcn_weights)
            else:
                imgs, masks = [], []
                for seq in self.train:
                    if "mask" not in seq.keys():
                        raise ValueError("--segmentation fcn: the training split has no masks to train on; "
                                         "pass --fcn-weights FILE")
                    step = max(1, len(seq) // 8)
                    imgs.extend(seq["rgb"][::step])
                    masks.extend(np.asarray(seq["mask"], bool)[::step])
                if self.progress:
                    print(f"compare: training the FCN segmentation on {len(imgs)} training frames ...", flush=True)
                self._fcn = train_fcn(np.stack(imgs[:400]), np.stack(masks[:400]), epochs=10, seed=self.seed)
        return self._fcn

    def _depths(self, seq, masks) -> np.ndarray:
        dep = self.spec.depth
        if dep == "oracle":
            return np.asarray(seq["depth"], np.float32)
        if dep == "relative":
            rel = np.asarray(seq["depth_relative"], float)
        else:
            from shape.dpt import load_dpt, predict_relative_depth
            if self._dpt is None:
                self._dpt = load_dpt(self.dpt_weights)
            rel = np.stack([predict_relative_depth(im, *self._dpt) for im in seq["rgb"]]).astype(float)
        anchors = alignment_anchors(self.meta)
        out = np.full(rel.shape, np.nan, np.float32)
        for k in tqdm(range(len(rel)), desc=f"align depth {getattr(seq, 'name', '')}", leave=False,
                      disable=not self.progress):
            try:
                out[k] = shape.align_relative_depth(rel[k], masks[k], seed=self.seed, **anchors)
            except ValueError:
                self.failed_alignments += 1           # the frame's reconstruction then fails, and is counted
        return out


class ViewedSequence(Sequence):
    """A dataset Sequence whose "mask" and "depth" come from a Views' backends; other keys pass through."""

    def __init__(self, seq: Sequence, views: Views):
        keys = tuple(sorted(set(seq.keys()) | {"mask", "depth"}))
        super().__init__(seq.name, len(seq), keys, getattr(seq, "attrs", {}))
        self.base, self.views = seq, views

    def _load(self, key: str, frames=slice(None)) -> np.ndarray:
        if key in ("mask", "depth"):
            masks, depths = self.views.arrays(self.base)
            return (masks if key == "mask" else depths)[frames]
        if frames == slice(None):
            return self.base[key]
        return self.base.read(key, frames)
