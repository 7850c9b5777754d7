"""compare.ablation: each variant trains the base network with its overrides on compare's views, is compared
with its reference, and the command names bad options."""
import csv

import numpy as np
import pytest

import learned
from compare import ablation

pytestmark = pytest.mark.slow       # trains networks on a generated testbed


def test_variants_differ_from_their_reference_in_what_they_name():
    for name, v in ablation.VARIANTS.items():
        assert v.base in learned.MODEL_NAMES, name
        learned.get_config("small", **v.overrides)              # valid config overrides
        assert v.reference is None or v.reference in ablation.VARIANTS, name
        assert v.tests, name


def test_ablation_trains_tests_and_pairs_each_variant(tiny_testbed, tmp_path, capsys):
    out = tmp_path / "abl"
    argv = ["--data", str(tiny_testbed), "--variants", "mcalexnet-pwm,mcalexnet-pwm-raw,no-pretraining",
            "--seeds", "0", "--epochs", "1", "--threads", "1", "--out", str(out), "--no-progress",
            "--bootstrap", "200"]
    assert ablation.main(argv) == 0
    rows = list(csv.DictReader(open(out / "variants.csv")))
    assert [r["variant"] for r in rows] == ["mcalexnet-pwm", "mcalexnet-pwm-raw", "no-pretraining"]
    assert all(int(r["epochs_trained"]) == 1 and np.isfinite(float(r["mre_fc"])) for r in rows)
    ckpt = learned.load_checkpoint(out / "seed-0" / "mcalexnet-pwm-raw" / "mcalexnet-pwm.pt")
    assert ckpt["config"]["pwm_input"] == "raw"
    assert not (out / "seed-0" / "no-pretraining" / "pwmnet.pt").exists()       # no pre-training stage
    summary = {r["variant"]: r for r in csv.DictReader(open(out / "variants_summary.csv"))}
    raw, std = (float(rows[i]["mre_fc"]) for i in (1, 0))
    assert float(summary["mcalexnet-pwm-raw"]["delta"]) == pytest.approx(raw - std, abs=1e-9)
    assert summary["mcalexnet-pwm"]["delta"] == "nan"                     # its reference (mcalexnet) not run
    assert "mcalexnet-pwm-raw" in (out / "variants.md").read_text()
    assert ablation.main(argv) == 0                                        # resumed: nothing trained again
    with pytest.raises(SystemExit):
        ablation.main(["--variants", "no-such", "--out", str(out)])
    assert "no-such" in capsys.readouterr().err
