"""Fixtures shared by every test file. Add yours below; keep the expensive ones session-scoped."""

import pytest


@pytest.fixture(scope="session")
def anny_body():
    """The Anny body model (float32, CPU), loaded once for the whole test session."""
    from pykin_grasp import body

    return body.load("anny")
