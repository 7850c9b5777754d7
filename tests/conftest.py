"""Fixtures shared by several test modules."""
import pytest


@pytest.fixture(scope="session")
def make_tiny_testbed(tmp_path_factory):
    """A function (n_sequences, n_frames) -> path of a tiny testbed dataset (80x60, seed 1), each size generated
    once per session; read-only."""
    import testbed
    made = {}

    def make(n_sequences: int, n_frames: int):
        key = (n_sequences, n_frames)
        if key not in made:
            path = tmp_path_factory.mktemp(f"tiny-testbed-{n_sequences}x{n_frames}") / "tb"
            testbed.generate_dataset(path, n_sequences=n_sequences, n_frames=n_frames, seed=1, width=80, height=60,
                                     workers=1, progress=False)
            made[key] = path
        return made[key]
    return make


@pytest.fixture(scope="session")
def tiny_testbed(make_tiny_testbed):
    """A tiny testbed dataset (3 sequences x 6 frames at 80x60, seed 1), generated once per session; read-only."""
    return make_tiny_testbed(3, 6)


@pytest.fixture(scope="session")
def quick_compare_run(tmp_path_factory):
    """A function (data, methods) -> output folder of ``python -m compare.run --quick`` with those methods
    (comma-separated) on dataset folder ``data``: one epoch, one thread, no progress bars, exit status 0 checked."""
    from compare.run import main

    def run(data, methods: str):
        out = tmp_path_factory.mktemp("compare-out")
        rc = main(["--methods", methods, "--data", str(data), "--quick", "--out", str(out), "--epochs", "1",
                   "--no-progress", "--threads", "1"])
        assert rc == 0, f"compare.run --methods {methods} exited with {rc}"
        return out
    return run


def pytest_collection_modifyitems(items):
    """A test that uses one of its module's ``SLOW_FIXTURES`` (end-to-end runs: the harness, a study, a rig of the
    second source) is marked ``slow``: ``make test`` runs it, ``pytest -m 'not slow'`` leaves it out."""
    for item in items:
        slow = getattr(getattr(item, "module", None), "SLOW_FIXTURES", ())
        if set(slow) & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
