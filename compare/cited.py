"""Values cited from the seed paper (Zhu, Bu, Li, Xu and Wang, "A three-dimensional force estimation method for
the cable-driven soft robot based on monocular images"): Table I (ablation) and Table II (related work).

Each row carries its source so that the tables can mark it "cited" and never mix it with measurements.
"""
from __future__ import annotations

from learned import TABLE_I as _NETWORKS


def _row(name: str, rmse: tuple, mre: tuple) -> dict:
    """A cited Table I row: the network's label and input types from learned.TABLE_I, the paper's numbers."""
    net = _NETWORKS[name]
    return {"label": net.label, "inputs": net.spec.input_types, "rmse": rmse, "mre": mre}


# Table I (label table_evaluation): RMSE in N, MRE in percent per axis Fx, Fy, Fz and |Fc|.
TABLE_I = [
    _row("scalexnet", rmse=(0.017, 0.025, 0.0150, 0.030), mre=(1.97, 3.15, 2.95, 2.78)),
    _row("mcalexnet", rmse=(0.016, 0.018, 0.014, 0.024), mre=(1.71, 1.89, 2.36, 2.06)),
    _row("mcalexnet-pwm", rmse=(0.042, 0.068, 0.027, 0.081), mre=(5.41, 8.10, 5.20, 7.93)),
    _row("mcalexpwmnet", rmse=(0.010, 0.010, 0.007, 0.012), mre=(1.15, 1.07, 1.44, 1.10)),
    _row("tmcalexpwmnet", rmse=(0.008, 0.008, 0.007, 0.009), mre=(0.97, 0.88, 1.36, 0.84)),
]
TABLE_I_SOURCE = "cited: paper Table I (real rig, 800 test sequences)"

# Table II (label table_comparison). mre in percent (None: "-" in the paper); time: what the text says.
TABLE_II = [
    {"group": "(a)", "contributors": "Aloi et al.", "cite": "aloi2019estimating", "method": "Deflection-based",
     "sensor": "External vision markers", "deflection": "3D", "mre": 6.7,
     "time": "~2.1 s (text, Sec. IV-D)"},
    {"group": "(a)", "contributors": "Al-Ahmad et al.", "cite": "al2021fbg", "method": "Deflection-based",
     "sensor": "FBGs", "deflection": "3D", "mre": 5.5, "time": None},
    {"group": "(a)", "contributors": "Diezinger et al.", "cite": "diezinger20223d", "method": "Deflection-based",
     "sensor": "Stereo-vision", "deflection": "3D", "mre": 2.2, "time": "real-time (text)"},
    {"group": "(b)", "contributors": "Back et al.", "cite": "back2015catheter", "method": "Deflection-based",
     "sensor": "External vision markers", "deflection": "2D", "mre": 10.5, "time": None},
    {"group": "(b)", "contributors": "Black et al.", "cite": "black2017parallel", "method": "Actuation-based",
     "sensor": "Actuator positions and forces", "deflection": "3D", "mre": 8.0, "time": None},
    {"group": "(b)", "contributors": "Khan et al.", "cite": "khan2017force", "method": "Deflection-based",
     "sensor": "FBGs", "deflection": "3D", "mre": 6.9, "time": None},
    {"group": "(b)", "contributors": "Hooshiar et al.", "cite": "hooshiar2020accurate", "method": "Deflection-based",
     "sensor": "External vision markers", "deflection": "2D", "mre": 7.5, "time": None},
    {"group": "(b)", "contributors": "Yasin et al.", "cite": "yasin2021joint", "method": "Actuation-based",
     "sensor": "Actuator forces", "deflection": "3D", "mre": 9.55, "time": None},
    {"group": "(b)", "contributors": "Aloi et al.", "cite": "aloi2022estimating", "method": "Deflection-based",
     "sensor": "External vision markers", "deflection": "3D", "mre": None, "time": None},
    {"group": "(b)", "contributors": "Diezinger et al.", "cite": "diezinger2023trirod", "method": "Deflection-based",
     "sensor": "Binocular-vision", "deflection": "3D", "mre": 10.5, "time": None},
    {"group": "(b)", "contributors": "Brumfiel et al.", "cite": "brumfiel2024image", "method": "Deflection-based",
     "sensor": "Monocular-vision", "deflection": "2D", "mre": 7.0, "time": None},
    {"group": "(b)", "contributors": "Proposed method (paper, TMCAlexPWMNet)", "cite": None,
     "method": "Deflection-based", "sensor": "Monocular-vision", "deflection": "3D", "mre": 0.84, "time": None},
]
TABLE_II_GROUPS = {"(a)": "elastic rod without actuation", "(b)": "soft robot with actuation",
                   "(c)": "this toolkit, measured here"}
