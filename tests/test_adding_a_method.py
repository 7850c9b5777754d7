"""docs/adding_a_method.md: its Python blocks run as written and register what the page says they do."""
import re
from pathlib import Path

import numpy as np
import pytest

import compare
import cosserat
import testbed
from compare import registry
from compare.harness import run_comparison
from compare.methods.physics import PhysicsMethod
from cosserat import models

DOC = Path(__file__).resolve().parents[1] / "docs" / "adding_a_method.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def doc_namespace():
    """Every Python block of the page executed in order in one namespace; the registrations undone after."""
    ns = {"__name__": "adding_a_method_doc"}
    try:
        for block in _blocks():
            exec(compile(block, str(DOC), "exec"), ns)
        yield ns
    finally:
        registry._REGISTRY.pop("pcc8", None)
        registry._REGISTRY.pop("zero", None)
        models._REGISTRY.pop("pcc8", None)


def test_the_page_has_the_two_examples():
    assert len(_blocks()) == 2


def test_the_rod_model_example_is_a_registered_model_that_round_trips_a_force(doc_namespace):
    robot = cosserat.TendonRobot()
    model = cosserat.build_model("pcc8", robot)
    assert isinstance(model, doc_namespace["FinePCC"]) and model.n_segments == 8 and "pcc8" in cosserat.available_models()
    tau, F = [1.0, 0.0, 0.4, 0.0], (0.03, -0.02, 0.0)
    truth = cosserat.solve_forward(model, tau, F)
    assert truth.converged and truth.model == "pcc8" and truth.state.shape == (16,)
    pts = truth.at(np.linspace(0.0, robot.length, 30))
    est = cosserat.estimate_tip_force(model, tau, pts)
    assert est.converged and est.shape.model == "pcc8"
    np.testing.assert_allclose(est.force[:2], F[:2], atol=1e-5)
    again = cosserat.estimate_tip_force(model, tau, pts, warm_start=est)     # its own estimate warm-starts it
    assert again.converged and np.allclose(again.force, est.force, atol=1e-6)
    finer = cosserat.solve_forward(cosserat.build_model("pcc", robot, n_segments=8), tau, F)
    np.testing.assert_array_equal(finer.positions, truth.positions)          # the same physics as pcc at 8 arcs


def test_the_physics_method_example_is_registered_on_that_model(doc_namespace):
    assert "pcc8" in compare.available_methods()
    method = compare.create_method("pcc8")
    assert isinstance(method, PhysicsMethod) and method.model == "pcc8" and method.family == "physics"
    est = cosserat.estimator_of(method.model)(cosserat.TendonRobot(), [1.0, 0, 0, 0],
                                               cosserat.solve_forward(cosserat.TendonRobot(), [1.0, 0, 0, 0])
                                               .at(np.linspace(0, 0.15, 20)))
    assert est.shape.model == "pcc8"


def test_the_minimal_method_runs_through_the_harness(doc_namespace, tiny_testbed):
    ds = testbed.load_dataset(tiny_testbed)
    result = run_comparison(ds, ["zero"], compare.RunConfig(quick=True, progress=False), progress=False)
    assert not result.skipped and "zero" in result.methods
    n_test = sum(len(seq) for seq in ds.split("test"))
    seq, frame, true, pred = result.predictions.arrays("zero")
    assert len(frame) == n_test and np.all(pred == 0.0)


def test_registering_a_non_method_or_a_taken_name_is_refused(doc_namespace):
    with pytest.raises(ValueError, match="Method subclass"):
        compare.register_method(object)
    with pytest.raises(ValueError, match="twice"):
        compare.register_method(type("Other", (compare.Method,), {"name": "zero"}))
    with pytest.raises(ValueError, match="RodModel subclass"):
        cosserat.register_model(object)
    with pytest.raises(ValueError, match="already registered"):
        cosserat.register_model(type("Other", (cosserat.RodModel,), {"name": "pcc8"}))
