"""The hybrid estimators, this toolkit's own: the Cosserat pipeline's estimate and covariance joined with a
network of the learned family, trained on the training split (docs/learned.md, "Hybrid").

Two designs, on the same backbone (TMCAlexPWMNet: Feature-pwm queries the views, LSTM over the sequence):

- `hybrid-token`: the physics force, its standard deviations and correlations are a fourth key/value token of
  the cross-attention; the network outputs a correction to the physics force and a variance per axis
  (Gaussian head, trained with the Gaussian NLL);
- `hybrid-fusion`: the network has a Gaussian head only and is fused with the physics estimate by inverse
  covariance weighting, frame by frame, with the physics' full 3x3 covariance (compare.fusion).

`hybrid` is the default design (the better one over the seeds measured; docs/learned.md). The physics
estimate is the `cosserat` method's own (same views, same calibration, shared through RunCache). Frames the
physics does not trust (reconstruction failed, not converged) get the network alone, with its variance.
The physics is optimistic on the training frames its calibration used (rig model, error model, coverage
check): those frames are kept as inputs of the sequence model but excluded from its loss and from the
variance calibration. Each network's variance is then scaled per axis on the held-out validation sequences
so that 2 sigma covers 95 % of their errors.
"""
from __future__ import annotations

import time

import numpy as np

import learned
from learned.training import split_sequences
from softforce.calibration import contact_of

from .. import fusion
from ..method import InputTypes, Prediction
from ..registry import register
from .networks import NetworkMethod
from .physics import CosseratMethod

#: validation frames in contact below which the variance scale is set on all validation frames
MIN_CONTACT_FRAMES = 10


#: epochs of the hybrid heads on the frozen encoder (default run, --quick); --epochs overrides both
HEAD_EPOCHS = {False: 40, True: 3}


class _HybridPhysics(CosseratMethod):
    """The `cosserat` method as a hybrid's physics stage: its calibration and estimates are the run's shared
    ones (RunCache); what it records goes under the hybrid's manifest entry."""

    def __init__(self, config, owner):
        super().__init__(config)
        self.owner = owner

    def record(self, key, value):
        """Record under the owning hybrid's entry, prefixed ``physics_``."""
        self.owner.record(f"physics_{key}", value)


def training_weights(train: list, frame_ids: dict) -> dict:
    """Training sequences and the physics calibration's frame ids {kind: [(name, frame)]} -> {name: (T,) weight},
    0 on the frames the calibration used (where the physics is optimistic), 1 elsewhere."""
    weights = {str(s.name): np.ones(len(s)) for s in train}
    for pairs in frame_ids.values():
        for name, k in pairs:
            if name in weights:
                weights[name][k] = 0.0
    return weights


def physics_input(pred: Prediction) -> np.ndarray:
    """A physics Prediction (forces, covariance, valid) -> (T, 13) network input (learned.pack_physics)."""
    cov = pred.covariance if pred.covariance is not None else np.full((len(pred.forces), 3, 3), np.nan)
    return learned.pack_physics(pred.forces, cov, pred.valid)


class HybridMethod(NetworkMethod):
    """Physics (Cosserat) + a Gaussian-head network of the learned family; ``design`` "token" or "fusion"."""

    family = "learned"
    uses_physics = True           # its physics token is the Cosserat pipeline's (compare.cells.PHYSICS_VERSION)
    own = True
    inputs = InputTypes(multi_inputs=True, pwm_info=True, time_series=True)
    approach = "Hybrid (physics + learned)"
    sensor = "Monocular-vision (RGB + depth + mask) + PWM"
    design = "token"
    base_name = "tmcalexpwmnet"

    def fit(self, train, meta):
        """Calibrate the physics (shared), estimate every training frame, train the network, calibrate its variance."""
        self.meta = meta
        t0 = time.perf_counter()
        self.physics = _HybridPhysics(self.config, self)
        self.physics.fit(train, meta)
        self.estimates = {str(s.name): self.physics.predict(s) for s in train}
        self.weights = training_weights(train, self.physics.shared.frame_ids)
        self.record("physics_training_frames", {
            "seconds": time.perf_counter() - t0, "frames": int(sum(len(s) for s in train)),
            "not_trusted": int(sum((~p.valid).sum() for p in self.estimates.values())),
            "excluded_calibration_frames": int(sum((w == 0).sum() for w in self.weights.values()))})
        super().fit(train, meta)
        self.scale, self.fused_scale = np.ones(3), np.ones(3)
        self._calibrate_variance(train)

    def background_models(self) -> list[str]:
        """The base network (trained as its own row is: one shared file), which a background process may train
        first (compare.background); none when this hybrid is given a checkpoint."""
        return [] if self.config.checkpoints.get(self.name) else [self.base_name]

    def _train(self, train, out):
        """The base network (TMCAlexPWMNet, trained as its own row is: shared file), then this design's heads on
        its frozen encoder (learned.train_hybrid) with the physics inputs and loss weights -> checkpoint path."""
        base = learned.train_model(self.base_name, list(train), config="small", out_dir=out,
                                   seed=int(self.config.seed), device="cpu", progress=self.config.progress,
                                   **self._training_overrides())
        physics = {n: physics_input(p) for n, p in self.estimates.items()} if self.design == "token" else None
        epochs = int(self.config.epochs) if self.config.epochs is not None else HEAD_EPOCHS[bool(self.config.quick)]
        self.record("base_checkpoint", str(base))
        return learned.train_hybrid(self.model_name, list(train), base, out, physics=physics,
                                    loss_weight=self.weights, epochs=epochs, seed=int(self.config.seed),
                                    progress=self.config.progress)

    def _gaussian(self, seq, phys: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """The network's mean (T,3) N and (calibrated) variance (T,3) N^2 on one sequence."""
        mean, var = self.predictor.predict_gaussian(seq, physics_input(phys) if self.design == "token" else None)
        return mean, var * self.scale

    def _combine(self, phys: Prediction, mean, var, fused_scale=None) -> tuple[np.ndarray, np.ndarray]:
        """This design's estimate: force (T,3) N and std (T,3) N (the fusion's std times ``fused_scale``, default
        the calibrated one)."""
        if self.design == "fusion":
            force, cov = fusion.fuse_gaussian(phys.forces, phys.covariance, phys.valid, mean, var)
            return force, np.sqrt(np.diagonal(cov, axis1=1, axis2=2)) * (
                self.fused_scale if fused_scale is None else fused_scale)
        return mean, np.sqrt(var)

    def _calibrate_variance(self, train) -> None:
        """Scale the network's variance per axis on the validation sequences (frames outside the calibration).

        The scale is set on the validation frames in contact, where the covariance's promise is counted: free
        frames are estimated near zero with small errors and would set a scale too small for contact (all the
        validation frames are used when fewer than MIN_CONTACT_FRAMES are in contact).
        """
        cfg = learned.get_config("small")
        _, val = split_sequences(list(train), cfg.val_fraction, cfg.split_seed)
        err, var, cal, truth, touch = [], [], [], [], []
        for seq in val:
            phys = self.estimates[str(seq.name)]
            mean, v = self._gaussian(seq, phys)
            keep = self.weights[str(seq.name)] > 0
            F = np.asarray(seq["force"], float)
            err.append((F - mean)[keep])
            var.append(v[keep])
            touch.append(contact_of(seq)[keep])
            cal.append((phys, mean, v, keep))
            truth.append(F[keep])
        record = {"validation_sequences": [str(s.name) for s in val]}
        try:
            e, v, c = np.concatenate(err), np.concatenate(var), np.concatenate(touch)
            on = c if c.sum() >= MIN_CONTACT_FRAMES else np.ones(len(c), bool)
            record["scaled_on"] = "contact frames" if c.sum() >= MIN_CONTACT_FRAMES else "all frames (few in contact)"
            self.scale = fusion.variance_scale(e[on], v[on])
            if self.design == "fusion":
                # the fused covariance assumes the two errors independent, and they are not: its std is
                # scaled too, on the same frames, so that the reported 2 sigma covers them
                fused = [self._combine(ph, m, w * self.scale, np.ones(3)) for ph, m, w, _ in cal]
                fe = np.concatenate([F - f[k] for (f, _), (_, _, _, k), F in zip(fused, cal, truth)])
                fs = np.concatenate([sd[k] for (_, sd), (_, _, _, k) in zip(fused, cal)])
                self.fused_scale = np.sqrt(fusion.variance_scale(fe[on], fs[on] ** 2))
                record["fused_std_scale"] = self.fused_scale.tolist()
        except (ValueError, IndexError) as e:
            record["skipped"] = str(e)
            self.record("variance_calibration", record)
            return
        out = {}
        for label, scale, fscale in (("raw", np.ones(3), np.ones(3)), ("calibrated", self.scale, None)):
            e_all, s_all = [], []
            for (phys, mean, v, keep), F in zip(cal, truth):
                f, s = self._combine(phys, mean, v * scale, fscale)   # v: the raw variance (scale 1 above)
                e_all.append(F - f[keep])
                s_all.append(s[keep])
            out[label] = fusion.coverage_2sigma(np.concatenate(e_all), np.concatenate(s_all))
        record.update(frames=int(sum(len(e) for e in err)), variance_scale=self.scale.tolist(),
                      validation_coverage_2sigma=out)
        self.record("variance_calibration", record)

    def predict(self, sequence) -> Prediction:
        """Physics estimate (shared with `cosserat`), then the network and this design's combination, per frame."""
        phys = self.physics.predict(sequence)
        T = len(sequence)
        t0 = time.perf_counter()
        mean, var = self._gaussian(sequence, phys)
        force, std = self._combine(phys, mean, var)
        added = np.full(T, (time.perf_counter() - t0) / max(T, 1))
        base = phys.frame_seconds if phys.frame_seconds is not None else np.zeros(T)
        info = {"physics_not_trusted": int((~phys.valid).sum()),
                "stage_seconds": {"physics": base, "hybrid_added": added}}
        return Prediction(force, np.all(np.isfinite(force), axis=1), base + added, info, std=std)


@register
class HybridToken(HybridMethod):
    """Physics token in TMCAlexPWMNet's cross-attention, residual on the physics force, Gaussian head."""

    name = "hybrid-token"
    label = "Hybrid: physics token + residual (ours)"
    model_name = "tmcalexpwmnet-token"
    design = "token"
    description = ("this toolkit's own: the cosserat estimate (force, std, correlations) as a fourth token of "
                   "TMCAlexPWMNet's cross-attention, LSTM, output = physics force + learned residual, Gaussian "
                   "head (NLL), variance calibrated on held-out training sequences")


@register
class HybridFusion(HybridMethod):
    """TMCAlexPWMNet with a Gaussian head, fused with the physics by inverse covariance weighting."""

    name = "hybrid-fusion"
    label = "Hybrid: precision-weighted fusion (ours)"
    model_name = "tmcalexpwmnet-gauss"
    design = "fusion"
    description = ("this toolkit's own: TMCAlexPWMNet with a Gaussian head (NLL, variance calibrated on held-out "
                   "training sequences) fused with the cosserat estimate and its full covariance by inverse "
                   "covariance weighting, per frame; the network alone where the physics is not trusted")


@register
class Hybrid(HybridToken):
    """The default hybrid design (see docs/learned.md for the ablation that chose it)."""

    name = "hybrid"
    label = "Hybrid (ours)"
    description = "this toolkit's own physics + learned estimator, default design (hybrid-token): " + HybridToken.description[len("this toolkit's own: "):]
