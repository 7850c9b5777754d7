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
