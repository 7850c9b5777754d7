"""The method interface every compared estimator implements, and the run configuration it receives."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def learned_precisions() -> tuple:
    """The networks' training precisions (learned.config.PRECISIONS; imported late: torch is heavy)."""
    from learned.config import PRECISIONS
    return PRECISIONS


@dataclass(frozen=True)
class InputTypes:
    """Table I input-type columns: several image channels, PWM information, time series (None: not applicable)."""

    multi_inputs: bool | None = None
    pwm_info: bool | None = None      # True: unified PWM feature / used; "concat": raw concatenation
    time_series: bool | None = None


@dataclass
class Reconstructed:
    """One sequence's reconstruction: points (list of (M, 3) m in B, or None), tip_observed (T,), seconds (T,),
    failed {frame: message}."""

    points: list
    tip_observed: np.ndarray
    seconds: np.ndarray
    failed: dict


@dataclass
class RunCache:
    """What the methods of one run share, by name: the views per ViewSpec, reconstructions per (views label,
    sequence), rig calibrations per views label, rod-model error models per (views label, model), the
    fitted centrelines per (method, sequence) {frame: (K, 3) m} that the overlay figure shows, the
    physics methods' estimates per (method, views label, sequence), which the hybrid methods reuse, and the
    networks trained in background processes per model name {"path", "seconds", "pid", "checkpoint_existed"}
    (compare.background)."""

    views: dict = field(default_factory=dict)
    reconstruction: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    model_calibration: dict = field(default_factory=dict)
    fitted_shapes: dict = field(default_factory=dict)
    estimates: dict = field(default_factory=dict)   # a physics method's Prediction per (method, views, sequence)
    trained: dict = field(default_factory=dict)     # model name -> what its background training returned


@dataclass
class RunConfig:
    """What every method is built with: quick mode, seed, checkpoints {name: path}, progress bars, shared cache.

    ``cache`` is shared by all methods of one run (e.g. the PWM -> tension calibration, reconstructions),
    ``records`` collects what a method wants written to the run manifest (JSON-serialisable values).
    """

    quick: bool = False
    seed: int = 0
    checkpoints: dict = field(default_factory=dict)
    progress: bool = True
    workdir: Path = Path("runs/compare/work")
    cache: RunCache = field(default_factory=RunCache)
    records: dict = field(default_factory=dict)
    epochs: int | None = None            # override of the networks' training epochs
    patience: int | None = None          # override of the networks' early-stopping patience (0: off)
    precision: str | None = None         # override of the networks' training arithmetic (learned.NetConfig.precision)
    views: object = None                 # the run's softforce.views.ViewSpec (None: auto, auto)
    fcn_weights: str | None = None       # a trained shape.fcn file for --segmentation fcn
    dpt_weights: str | None = None       # a local DPT folder for --depth dpt
    calibration_frames: dict | None = None   # physics calibration frames {"free", "contact", "check"} (None: mode's)

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.epochs is not None and (isinstance(self.epochs, bool) or int(self.epochs) != self.epochs
                                        or self.epochs < 1):
            raise ValueError(f"epochs must be a positive integer or None, got {self.epochs!r}")
        if self.patience is not None and (isinstance(self.patience, bool) or int(self.patience) != self.patience
                                          or self.patience < 0):
            raise ValueError(f"patience must be a non-negative integer or None, got {self.patience!r}")
        if self.precision is not None and self.precision not in learned_precisions():
            raise ValueError(f"precision must be one of {learned_precisions()} or None, got {self.precision!r}")
        if self.calibration_frames is not None:
            cf = dict(self.calibration_frames)
            if set(cf) != {"free", "contact", "check"} or any(isinstance(v, bool) or int(v) != v or v < 0
                                                               for v in cf.values()):
                raise ValueError("calibration_frames must map free, contact and check to counts >= 0, got "
                                 f"{self.calibration_frames!r}")
            self.calibration_frames = {k: int(v) for k, v in cf.items()}
        self.workdir = Path(self.workdir)


@dataclass
class Prediction:
    """One sequence's estimates: forces (T, 3) N in B (NaN where the method gave no trusted answer).

    ``valid`` (T,) is False on frames without a trusted estimate (not converged, reconstruction failed);
    ``frame_seconds`` (T,) optional per-frame compute time in s (else the harness divides wall time by T);
    ``info`` optional per-sequence details for the manifest (counts, messages).
    """

    forces: np.ndarray
    valid: np.ndarray | None = None
    frame_seconds: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    std: np.ndarray | None = None        # (T, 3) N: the method's own standard deviation per axis, if it has one
    covariance: np.ndarray | None = None  # (T, 3, 3) N^2: its full covariance, if it has one (not written out)
    contact: np.ndarray | None = None     # (T,) its probability that the tip touches the plate (NaN: no decision)

    def __post_init__(self):
        f = np.asarray(self.forces, dtype=float)
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"forces must have shape (T, 3), got {f.shape}")
        self.forces = f
        v = np.all(np.isfinite(f), axis=1) if self.valid is None else np.asarray(self.valid, dtype=bool)
        if v.shape != (len(f),):
            raise ValueError(f"valid must have shape ({len(f)},), got {v.shape}")
        self.valid = v & np.all(np.isfinite(f), axis=1)
        self.forces = np.where(self.valid[:, None], f, np.nan)
        if self.std is not None:
            sd = np.asarray(self.std, dtype=float)
            if sd.shape != f.shape or np.any(sd[self.valid] < 0) or not np.all(np.isfinite(sd[self.valid])):
                raise ValueError(f"std must be ({len(f)}, 3) finite values >= 0 on valid frames, got shape {sd.shape}")
            self.std = np.where(self.valid[:, None], sd, np.nan)
        if self.covariance is not None:
            cov = np.asarray(self.covariance, dtype=float)
            if cov.shape != (len(f), 3, 3) or not np.all(np.isfinite(cov[self.valid])):
                raise ValueError(f"covariance must be ({len(f)}, 3, 3) finite on valid frames, got shape {cov.shape}")
            self.covariance = np.where(self.valid[:, None, None], cov, np.nan)
        if self.contact is not None:
            c = np.asarray(self.contact, dtype=float)
            if c.shape != (len(f),):
                raise ValueError(f"contact must have shape ({len(f)},), got {c.shape}")
            self.contact = np.where(self.valid, c, np.nan)
        if self.frame_seconds is not None:
            t = np.asarray(self.frame_seconds, dtype=float)
            if t.shape != (len(f),) or np.any(~np.isfinite(t)) or np.any(t < 0):
                raise ValueError(f"frame_seconds must be ({len(f)},) finite seconds >= 0, got shape {t.shape}")
            self.frame_seconds = t


class Method:
    """Base class of a compared method: ``fit(train, meta)`` once, then ``predict(sequence) -> Prediction``.

    Class attributes describe it in the tables: ``name`` (registry and CSV name), ``label`` (table name),
    ``family`` ("physics" or "learned"), ``inputs`` (Table I columns), ``approach``/``sensor``/``deflection``
    (Table II columns), ``description`` (one line for docs and the manifest), ``uses_ground_truth`` (a
    diagnostic bound fed with ground truth: marked † in the tables, never bold, dashed in the figures).
    """

    name = ""
    label = ""
    family = "physics"
    inputs = InputTypes()
    approach = "Deflection-based"
    sensor = "Monocular-vision"
    deflection = "3D"
    description = ""
    uses_ground_truth = False     # True for diagnostic bounds fed with true shape/tension (not estimators)
    uncertainty_note = ""         # what the method's uncertainty cannot promise, set by fit ("" when nothing)
    own = False                   # True for this toolkit's own methods (labelled so in the tables)
    views = None                  # None: the run's segmentation and depth; a softforce.views.ViewSpec otherwise
    background_fit_s = 0.0        # seconds of this method's fit spent in a background process (set by its fit)

    def __init__(self, config: RunConfig):
        if not isinstance(config, RunConfig):
            raise ValueError(f"config must be a RunConfig, got {type(config).__name__}")
        self.config = config
        self.meta: dict = {}

    def fit(self, train: list, meta: dict) -> None:
        """Prepare on the training sequences (calibrate, train); ``meta`` is the dataset's meta dict."""
        self.meta = meta

    def predict(self, sequence) -> Prediction:
        """Estimate the tip force (T, 3) N in B for every frame of one sequence."""
        raise NotImplementedError

    def background_models(self) -> list[str]:
        """The networks (learned model names) this method's ``fit`` would train that a background process may
        train first (compare.background); none unless the method says so."""
        return []

    def record(self, key: str, value) -> None:
        """Store a JSON-serialisable value under this method's entry of the run manifest."""
        self.config.records.setdefault(self.name, {})[key] = value
