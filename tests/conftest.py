"""Fixtures shared by several test modules."""
import pytest


@pytest.fixture(scope="session")
def tiny_testbed(tmp_path_factory):
    """A tiny testbed dataset (3 sequences x 6 frames at 80x60, seed 1), generated once per session; read-only."""
    import testbed
    path = tmp_path_factory.mktemp("tiny-testbed") / "tb"
    testbed.generate_dataset(path, n_sequences=3, n_frames=6, seed=1, width=80, height=60, workers=1,
                             progress=False)
    return path
