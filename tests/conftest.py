"""Fixtures shared by the test modules."""

import importlib.util
import os
from pathlib import Path

import pytest
import torch

from minireg.lie_sampling import random_se3


@pytest.fixture(scope="module")
def one_thread():
    """Tiny tensors gain nothing from threads, and a shared, busy CPU makes them much slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def load_script():
    """``load(path)``: the script at ``path`` (relative to the repository root, e.g.
    ``"data_scripts/download_bop.py"``) imported as a module, so a test calls its functions."""
    root = Path(__file__).resolve().parents[1]

    def load(path):
        spec = importlib.util.spec_from_file_location(Path(path).stem, root / path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def make_tiny_bop():
    """``make(root, splits, seed)``: a synthetic BOP dataset of the primitive objects at ``root``
    (``splits``: ``{split: (scenes, images per scene)}``), objects 0.4 to 0.7 m from the camera."""
    from minireg.data import render, render_bop  # the renderer: only for the tests using it

    config = render.SynthConfig(layout=render.SceneLayout(z_range=(0.4, 0.7)))

    def make(root, splits, seed):
        return render_bop.make_synthetic_bop(root, render.primitive_objects(), splits, seed=seed,
                                             config=config)

    return make


@pytest.fixture(scope="module")
def tiny_bop_seed11(make_tiny_bop, tmp_path_factory):
    """A tiny BOP dataset, seed 11: ``test`` 1 scene of 5 images, ``train_synt`` 1 scene of 4."""
    return make_tiny_bop(tmp_path_factory.mktemp("pairs") / "ds",
                         {"test": (1, 5), "train_synt": (1, 4)}, seed=11)


@pytest.fixture(scope="module")
def tiny_bop_seed3(make_tiny_bop, tmp_path_factory):
    """A tiny BOP dataset, seed 3: ``test`` 1 scene of 4 images, ``train_synt`` 1 scene of 2."""
    return make_tiny_bop(tmp_path_factory.mktemp("synth") / "ds",
                         {"test": (1, 4), "train_synt": (1, 2)}, seed=3)


@pytest.fixture(scope="session")
def random_poses():
    """``poses(n=20, seed=0, dtype=torch.float32)``: ``(n, 4, 4)`` random transforms, uniform
    rotations and translations of std 0.05 (m), the same for the same ``seed``."""

    def poses(n=20, seed=0, dtype=torch.float32):
        generator = torch.Generator().manual_seed(seed)
        return random_se3(n, trans_scale=0.05, generator=generator, dtype=dtype)

    return poses


class _RunsCode:
    """Unpickled, this runs a shell command that touches ``marker``: what a hostile file holds."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture
def hostile(tmp_path):
    """``(obj, marker)``: an object whose unpickling would create the file ``marker``."""
    marker = tmp_path / "code-ran"
    return _RunsCode(marker), marker
