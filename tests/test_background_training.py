"""compare.background: the networks trained in background processes beside the physics give the same networks
as training them in the run's own process, the results come back in the order asked for, and a worker that
dies leaves the main process to train the network itself."""
import os
import signal
import time

import numpy as np
import pytest
import torch

import rigdata
from compare.background import BackgroundTraining, _tasks, background_models
from compare.harness import run_comparison
from compare.method import RunConfig
from compare.registry import create_method

torch.set_num_threads(1)

SLOW_FIXTURES = ("data",)
METHODS = ["scalexnet", "cosserat-oracle", "tmcalexpwmnet", "mcalexpwmnet"]


@pytest.fixture(scope="module")
def data(make_tiny_testbed):
    return make_tiny_testbed(4, 9)


def _config(tmp_path, name):
    return RunConfig(quick=True, epochs=1, progress=False, workdir=tmp_path / name)


def test_the_pwm_networks_share_one_task_the_temporal_one_first():
    assert _tasks(["scalexnet", "mcalexnet", "mcalexpwmnet", "tmcalexpwmnet"]) == [
        ["tmcalexpwmnet", "mcalexpwmnet"], ["mcalexnet"], ["scalexnet"]]
    assert _tasks(["scalexnet"]) == [["scalexnet"]]
    assert _tasks([]) == []


def test_methods_name_the_networks_their_fit_trains(tmp_path):
    cfg = RunConfig(checkpoints={"mcalexnet": str(tmp_path / "m.pt")})
    methods = [create_method(n, cfg) for n in ("cosserat", "scalexnet", "mcalexnet", "hybrid-token",
                                                "tmcalexpwmnet", "hybrid-fusion")]
    # the hybrids' base is the temporal network, trained once; a network given a checkpoint trains nothing
    assert background_models(methods) == ["scalexnet", "tmcalexpwmnet"]


def test_background_training_gives_the_same_networks_in_the_order_asked_for(data, tmp_path):
    ds = rigdata.load_dataset(data)
    torch.set_num_threads(1)                     # other test files of this process may have set another count
    here = run_comparison(ds, METHODS, _config(tmp_path, "here"), progress=False)
    apart = run_comparison(ds, METHODS, _config(tmp_path, "apart"), progress=False, train_workers=2)
    assert [r["method"] for r in apart.runtime] == METHODS == [r["method"] for r in here.runtime]
    # the physics first, beside the trainings; then each network as soon as it is trained
    assert apart.fit_order[0] == "cosserat-oracle" and sorted(apart.fit_order) == sorted(METHODS)
    assert apart.fit_order.index("tmcalexpwmnet") < apart.fit_order.index("mcalexpwmnet")   # one task, in turn
    assert here.fit_order == METHODS
    assert torch.get_num_threads() == 1          # the run's own thread count is given back
    assert apart.predictions.methods() == METHODS
    a, b = np.array([r[3:] for r in apart.predictions.rows]), np.array([r[3:] for r in here.predictions.rows])
    assert [r[:3] for r in apart.predictions.rows] == [r[:3] for r in here.predictions.rows]
    assert len(a) > 0 and np.isfinite(a[:, 3:6]).any()
    np.testing.assert_array_equal(a, b)          # one torch thread either way: the same arithmetic
    for name in ("scalexnet", "tmcalexpwmnet", "mcalexpwmnet"):
        trained = apart.methods[name].config.records[name]["trained"]
        assert trained["trained_in_background_process"] and not trained["reused_finished_checkpoint"]
        assert apart.methods[name].background_fit_s > 0
        assert not here.methods[name].config.records[name]["trained"]["trained_in_background_process"]
    fit = {r["method"]: r["fit_s"] for r in apart.runtime}
    assert fit["scalexnet"] >= apart.methods["scalexnet"].background_fit_s


def test_a_killed_worker_is_reported_and_the_main_process_trains_instead(data, tmp_path, capsys):
    ds = rigdata.load_dataset(data)
    cfg = RunConfig(quick=True, epochs=50, progress=False, workdir=tmp_path / "w")
    with BackgroundTraining(ds.root, ["scalexnet"], cfg, workers=1) as bg:
        deadline = time.time() + 120
        while not bg._pool._processes and time.time() < deadline:
            time.sleep(0.05)
        for pid in list(bg._pool._processes):
            os.kill(pid, signal.SIGKILL)
        assert bg.wait("scalexnet") is None
        assert "scalexnet" in bg.failed and bg.wait("scalexnet") is None     # reported once
    assert "background training of scalexnet failed" in capsys.readouterr().out


def test_bad_input_in_a_worker_is_raised_where_the_network_is_waited_for(tmp_path):
    cfg = RunConfig(quick=True, epochs=1, progress=False, workdir=tmp_path / "w")
    with BackgroundTraining(tmp_path / "no-such-folder", ["scalexnet"], cfg, workers=1) as bg:
        with pytest.raises(ValueError):
            bg.wait("scalexnet")
    with pytest.raises(ValueError, match="workers"):
        BackgroundTraining(tmp_path, ["scalexnet"], cfg, workers=0)


def test_compare_run_trains_in_the_background_by_default_on_two_threads(data, tmp_path):
    import json
    from compare.run import main
    for extra, expected in (([], True), (["--train-workers", "0"], False)):
        out = tmp_path / f"out{len(extra)}"
        assert main(["--methods", "scalexnet", "--data", str(data), "--quick", "--epochs", "1", "--threads", "2",
                     "--out", str(out), "--no-progress", *extra]) == 0
        records = json.loads((out / "manifest.json").read_text())["records"]["scalexnet"]
        assert records["trained"]["trained_in_background_process"] is expected
    torch.set_num_threads(1)


_ORPHAN_SCRIPT = """
import os, time
from concurrent.futures import ProcessPoolExecutor
from compare.cell_runner import init_worker, worker_context

if __name__ == "__main__":
    pool = ProcessPoolExecutor(1, mp_context=worker_context(), initializer=init_worker, initargs=(1,))
    print(pool.submit(os.getpid).result(), flush=True)
    pool.submit(time.sleep, 120)
    time.sleep(120)
"""


def test_a_worker_exits_when_the_process_that_started_it_is_killed(tmp_path):
    """SIGKILL on a study or a run cannot shut its pool down: its workers end themselves, not train on unseen."""
    import subprocess
    import sys
    script = tmp_path / "orphan.py"
    script.write_text(_ORPHAN_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker = int(proc.stdout.readline())
    os.kill(worker, 0)                                  # alive while its parent is
    proc.kill()
    proc.wait(10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail(f"worker {worker} still runs 20 s after its parent was killed")
