"""Fixtures shared by every test file. Add yours below; keep the expensive ones session-scoped."""

import pytest


@pytest.fixture(scope="session")
def anny_body():
    """The Anny body model (float32, CPU), loaded once for the whole test session."""
    from pykin_grasp import body

    return body.load("anny")


@pytest.fixture(scope="session")
def synthetic_smplx_dir(tmp_path_factory):
    """A folder with a synthetic SMPLX_NEUTRAL.npz (+ MANO ids), written once for the session
    (`smplx_synthetic.write_synthetic_smplx`, seed 0). Read it only: copy or link it to change it."""
    from smplx_synthetic import write_synthetic_smplx

    return write_synthetic_smplx(tmp_path_factory.mktemp("synthetic_smplx"))
