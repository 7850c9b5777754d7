"""The three studies' plans (which cells) and their aggregation (cell predictions -> study rows).

Every number comes from a cell's predictions through compare's metric functions (Predictions.metrics, i.e.
force_metrics and coverage_2sigma) or from compare.intervals (bootstrap over test sequences).
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from . import intervals, perturb
from .cells import cell_dir, cell_key, load_cell
from .metrics import uncertainty_note_of
from .registry import method_class

__all__ = ["STUDIES", "base_spec", "plan_robustness", "plan_seeds", "plan_data_size", "robustness_rows",
           "seed_summary", "data_size_rows", "crossing_point", "family_of"]

STUDIES = ("robustness", "seeds", "data-size")
DEFAULT_METHODS = {
    "robustness": "cosserat,pcc,prbm,scalexnet,tmcalexpwmnet",
    "seeds": "cosserat,pcc,prbm,scalexnet,mcalexnet,mcalexnet-pwm,mcalexpwmnet,tmcalexpwmnet",
    "data-size": "cosserat,pcc,prbm,scalexnet,tmcalexpwmnet",
}
DEFAULT_SIZES = {False: "5,10,20,40,all", True: "2,4,all"}
#: physics calibration frames (free + contact, split evenly; the check frames stay at the mode's count)
DEFAULT_CALIBRATION = {False: "10,20,50,100", True: "16,48"}
#: per-seed columns of a network's training: epochs run, the best (kept) epoch, whether early stopping ended it,
#: the same for its PWM pre-training (when it has one), and the seconds its epochs took
TRAINING_COLUMNS = ("epochs_trained", "best_epoch", "stopped_early", "pretrain_epochs_trained", "pretrain_best_epoch",
                    "training_epoch_seconds")
METRICS = ("mre_fx", "mre_fy", "mre_fz", "mre_fc", "rmse_fx", "rmse_fy", "rmse_fz", "rmse_fc", "coverage_2sigma",
           "coverage_2sigma_contact", "coverage_2sigma_free")


def _row_metrics(m: dict) -> dict:
    """A cell's metrics row -> the study's numbers (METRICS, NaN where the cell has none) and its uncertainty note
    ('' when none: what the method's σ cannot promise, compare.metrics)."""
    return {**{k: m.get(k, float("nan")) for k in METRICS}, "uncertainty_note": uncertainty_note_of(m)}


def family_of(name: str) -> str:
    """"physics" or "learned": the family of a registered method."""
    return getattr(method_class(name), "family", "physics")


def base_spec(study: str, args) -> dict:
    """The spec fields every cell of a study shares (mode, epochs, early-stopping patience, views; the networks'
    precision only when given, so that the keys of cells without it stay those of earlier studies)."""
    spec = {"study": study, "quick": bool(args.quick), "epochs": args.epochs,
            "patience": getattr(args, "patience", None), "segmentation": args.segmentation,
            "depth": args.depth, "perturbation": perturb.BASELINE, "magnitude": None, "input": False,
            "seed": int(getattr(args, "seed", 0)), "n_train": None, "calibration_frames": None, "max_test_frames": args.max_test_frames}
    if getattr(args, "precision", None) is not None:
        spec["precision"] = args.precision
    return spec


def _split(methods: list) -> tuple[list, list]:
    phys = [m for m in methods if family_of(m) == "physics"]
    return phys, [m for m in methods if m not in phys]


# --- plans -----------------------------------------------------------------------------------------------
def plan_robustness(methods: list, base: dict, perturbations: list, root_train, digest: str,
                    root_cells) -> tuple[list, list]:
    """(phase 1, phase 2) cell specs: the physics baseline (which saves its calibration), the physics cells of
    every declared-rig perturbation and the networks' baseline cell (which trains them) first; then the
    test-input perturbation cells: physics with the baseline's calibration, networks with its checkpoints."""
    phys, nets = _split(methods)
    quick = base["quick"]
    first, second = [], []
    calibrated = None
    if phys:
        phys_base = dict(base, methods=phys, share_calibration=True)
        first.append(phys_base)
        calibrated = str(cell_dir(root_cells, cell_key(phys_base, digest)))
    train_key = None
    if nets:
        train_spec = dict(base, methods=nets)
        train_key = cell_key(train_spec, digest)[:16]
        workdir = str(root_train / f"robustness-{train_key}")
        first.append(dict(train_spec, runtime={"workdir": workdir}))
    for p in perturbations:
        for m in p.magnitudes_for(quick):
            cell = dict(base, perturbation=p.name, magnitude=m, input=p.kind == "input")
            if phys and p.kind == "input":       # the training split is unchanged: so is the calibration
                second.append(dict(cell, methods=phys, calibrated_by=calibrated[-16:],
                                   runtime={"calibration_from": calibrated}))
            elif phys:
                first.append(dict(cell, methods=phys))
            if nets and "learned" in p.families:
                ck = {n: f"{root_train}/robustness-{train_key}/learned/{n}.pt" for n in nets}
                second.append(dict(cell, methods=nets, trained_by=train_key, runtime={"checkpoints": ck}))
    return first, second


def _variant_cells(base: dict, phys: list, nets: list, root_train, prefix: str, digest: str, **variant) -> list:
    """One cell of every physics method and one per network (training in its own folder PREFIX-<key>), each
    the base spec with ``variant`` applied."""
    out = [dict(base, methods=phys, **variant)] if phys else []
    for n in nets:
        spec = dict(base, methods=[n], **variant)
        spec["runtime"] = {"workdir": str(root_train / f"{prefix}-{cell_key(spec, digest)[:16]}")}
        out.append(spec)
    return out


def plan_seeds(methods: list, base: dict, seeds: list, root_train, digest: str) -> list:
    """Cell specs: the physics methods per seed (the calibration subsample's seed) and each network per seed
    (its training seed), each network cell training in its own folder."""
    phys, nets = _split(methods)
    return [c for s in seeds for c in _variant_cells(base, phys, nets, root_train, "seeds", digest, seed=s)]


def plan_data_size(methods: list, base: dict, sizes: list, calibration: list, n_train: int, root_train,
                   digest: str) -> list:
    """Cell specs: every method at each number of training sequences (networks train on them, physics
    calibrates on them), and the physics methods at each number of calibration frames (all sequences)."""
    phys, nets = _split(methods)
    out = [c for n in sizes for c in _variant_cells(base, phys, nets, root_train, "size", digest,
                                                     n_train=None if n >= n_train else n)]
    if phys:
        from .physics import CALIBRATION_FRAMES
        mode = CALIBRATION_FRAMES[bool(base["quick"])]
        for k in calibration:
            if k == mode["free"] + mode["contact"] and mode["free"] == k // 2:
                # the mode's own counts: the same cell as the whole split's (computed once)
                out.append(dict(base, methods=phys, runtime={"as_calibration_frames": k}))
                continue
            out.append(dict(base, methods=phys, calibration_frames={"free": k // 2, "contact": k - k // 2,
                                                                    "check": mode["check"]}))
    return out


# --- aggregation -----------------------------------------------------------------------------------------
def _metrics_of(preds) -> dict:
    return {m["method"]: m for m in preds.metrics()} if preds.rows else {}


def _sorted_terms(preds, method: str, fmax: float) -> tuple[np.ndarray, np.ndarray]:
    """(|Fc| MRE per-frame terms (N,), sequence labels (N,)) of one method, frames sorted by (sequence, frame)."""
    seq, frame, t, p = preds.arrays(method)
    order = np.lexsort((frame, seq.astype(str)))
    return intervals.frame_terms(t[order], p[order], fmax)["mre_fc"], seq[order].astype(str)


def robustness_rows(specs: list, digest: str, root, n_boot: int = intervals.N_BOOT) -> list[dict]:
    """One row per (perturbation, magnitude, method): |Fc| MRE, RMSE, coverage, frames, change of |Fc| MRE
    against the unperturbed baseline with its paired-bootstrap interval over test sequences (and whether it is
    significant), and the calibrated modulus and gain of the physics cells."""
    rows, terms = [], {}
    for spec in specs:
        preds, cell = load_cell(root, cell_key(spec, digest))
        if not cell.get("calibration") and cell.get("calibration_from"):      # reused: the source's calibration
            cell = dict(cell, calibration=json.loads((Path(cell["calibration_from"]) / "cell.json").read_text())
                        .get("calibration"))
        cal = next(iter(cell.get("calibration", {}).values()), {}) if cell.get("calibration") else {}
        for name, m in _metrics_of(preds).items():
            terms[(spec["perturbation"], str(spec["magnitude"]), name)] = _sorted_terms(preds, name, m["fmax"])
            p = None if spec["perturbation"] == perturb.BASELINE else perturb.perturbation(spec["perturbation"])
            rows.append({"perturbation": spec["perturbation"], "magnitude": spec["magnitude"],
                         "unit": "" if p is None else p.unit, "method": name, "family": family_of(name),
                         **_row_metrics(m), "n_frames": m["n_frames"],
                         "n_test_frames": cell["n_test_frames"],
                         "calibrated_modulus_Pa": cal.get("youngs_modulus_Pa") if family_of(name) == "physics"
                         else None,
                         "calibrated_gain_mean": (float(np.mean(cal["gain"])) if cal.get("gain") and
                                                  family_of(name) == "physics" else None)})
    base = {r["method"]: r for r in rows if r["perturbation"] == perturb.BASELINE}
    for r in rows:
        b = base.get(r["method"])
        r["delta_mre_fc"] = r["mre_fc"] - b["mre_fc"] if b else float("nan")
        r["delta_lo"] = r["delta_hi"] = float("nan")
        r["delta_significant"] = False
        if b is not None and r["perturbation"] != perturb.BASELINE:
            mine, groups = terms[(r["perturbation"], str(r["magnitude"]), r["method"])]
            ref, ref_groups = terms[(perturb.BASELINE, "None", r["method"])]
            if len(mine) == len(ref) and np.array_equal(groups, ref_groups):
                d = intervals.paired_bootstrap(mine, ref, groups, n_boot)
                r["delta_lo"], r["delta_hi"], r["delta_significant"] = d["lo"], d["hi"], d["significant"]
    return rows


def robustness_headline(rows: list) -> list[dict]:
    """Per method: the perturbation (and magnitude) that raised its |Fc| MRE most, and by how much."""
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method and r["perturbation"] != perturb.BASELINE
                and np.isfinite(r["delta_mre_fc"])]
        if mine:
            w = max(mine, key=lambda r: r["delta_mre_fc"])
            out.append({"method": method, "perturbation": w["perturbation"], "magnitude": w["magnitude"],
                        "unit": w["unit"], "delta_mre_fc": w["delta_mre_fc"], "mre_fc": w["mre_fc"],
                        "delta_lo": w.get("delta_lo"), "delta_hi": w.get("delta_hi"),
                        "significant": bool(w.get("delta_significant"))})
    return out


def _frames(preds, method: str):
    seq, frame, t, p = preds.arrays(method)
    return seq, frame, t, p, preds.stds(method)


def seed_summary(specs: list, digest: str, root, n_boot: int = intervals.N_BOOT, boot_seed: int = 0) -> dict:
    """Seeds study -> {"per_seed": rows (method, seed, metrics), "summary": rows (method, metric mean and std
    over seeds, two-stage bootstrap CI over test sequences and seeds), "ranking": pairwise paired-bootstrap rows
    of |Fc| MRE, "order": methods by mean |Fc| MRE}."""
    per_seed, terms, groups, fmax = [], {}, None, None
    for spec in specs:
        preds, cell = load_cell(root, cell_key(spec, digest))
        if not preds.rows:
            continue
        f = preds.fmax()
        fmax = f if fmax is None else fmax
        for name, m in _metrics_of(preds).items():
            trained = (cell.get("training") or {}).get(name, {})
            per_seed.append({"method": name, "seed": spec["seed"], **_row_metrics(m),
                             "n_frames": m["n_frames"], **{k: trained.get(k) for k in TRAINING_COLUMNS}})
            seq, frame, t, p, sd = _frames(preds, name)
            order = np.lexsort((frame, seq.astype(str)))
            ft = intervals.frame_terms(t[order], p[order], fmax, sd[order] if np.isfinite(sd).any() else None)
            terms.setdefault(name, []).append(ft)
            groups = seq[order].astype(str)
    summary = []
    mean_terms = {}
    for name, runs in terms.items():
        keys = [k for k in METRICS if k in runs[0]]
        mean_terms[name] = {k: np.stack([r[k] for r in runs]) for k in keys}      # (n_seeds, N)
        row = {"method": name, "family": family_of(name), "n_seeds": len(runs)}
        vals = [r for r in per_seed if r["method"] == name]
        for k in ("epochs_trained", "best_epoch"):
            v = np.array([r[k] for r in vals if r.get(k) is not None], float)
            row[f"{k}_mean"] = float(v.mean()) if v.size else float("nan")
        for k in METRICS:
            v = np.array([r[k] for r in vals], float)
            row[f"{k}_mean"] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
            row[f"{k}_std"] = float(np.nanstd(v, ddof=1)) if np.isfinite(v).sum() > 1 else float("nan")
            if k in mean_terms[name]:
                ci = intervals.bootstrap_mean_ci(mean_terms[name][k], groups, k, n_boot, seed=boot_seed)
                row[f"{k}_lo"], row[f"{k}_hi"] = ci["lo"], ci["hi"]
            else:
                row[f"{k}_lo"] = row[f"{k}_hi"] = float("nan")
        row["uncertainty_note"] = "; ".join(f"seed {r['seed']}: {r['uncertainty_note']}" for r in vals
                                            if r["uncertainty_note"])
        summary.append(row)
    order = sorted(mean_terms, key=lambda n: next(r["mre_fc_mean"] for r in summary if r["method"] == n))
    ranking = []
    for a, b in itertools.combinations(order, 2):
        d = intervals.paired_bootstrap(mean_terms[a]["mre_fc"], mean_terms[b]["mre_fc"], groups, n_boot,
                                       seed=boot_seed)
        ranking.append({"better": a, "worse": b, **d})
    return {"per_seed": per_seed, "summary": sorted(summary, key=lambda r: order.index(r["method"])),
            "ranking": ranking, "order": order, "fmax": fmax,
            "n_test_sequences": 0 if groups is None else len(set(groups))}


def data_size_rows(specs: list, digest: str, root) -> list[dict]:
    """One row per (axis, size, method): axis "train_sequences" or "calibration_frames", |Fc| MRE etc."""
    rows = []
    for spec in specs:
        preds, cell = load_cell(root, cell_key(spec, digest))
        if spec.get("calibration_frames"):
            axis, n = "calibration_frames", spec["calibration_frames"]["free"] + spec["calibration_frames"]["contact"]
        elif spec.get("runtime", {}).get("as_calibration_frames"):
            axis, n = "calibration_frames", spec["runtime"]["as_calibration_frames"]
        else:
            axis, n = "train_sequences", cell["n_train"]
        for name, m in _metrics_of(preds).items():
            rows.append({"axis": axis, "size": int(n), "method": name, "family": family_of(name),
                         **_row_metrics(m), "n_frames": m["n_frames"]})
    return rows


def crossing_point(rows: list) -> dict | None:
    """Along the training-sequence axis: the size where the best network's |Fc| MRE crosses the best physics
    method's (linear interpolation between measured sizes), or None when the curves do not cross."""
    ax = [r for r in rows if r["axis"] == "train_sequences"]
    sizes = sorted({r["size"] for r in ax})
    best = {}
    for fam in ("physics", "learned"):
        v = []
        for n in sizes:
            x = [r["mre_fc"] for r in ax if r["size"] == n and r["family"] == fam and np.isfinite(r["mre_fc"])]
            v.append(min(x) if x else np.nan)
        best[fam] = np.array(v)
    d = best["learned"] - best["physics"]
    for i in range(len(sizes) - 1):
        if np.isfinite(d[i]) and np.isfinite(d[i + 1]) and np.sign(d[i]) != np.sign(d[i + 1]) and d[i] != 0:
            n = sizes[i] + (sizes[i + 1] - sizes[i]) * d[i] / (d[i] - d[i + 1])
            return {"size": float(n), "between": [sizes[i], sizes[i + 1]],
                    "networks_better_above": bool(d[i + 1] < 0)}
    return None
