"""The package imports and its compiled core is the one built from this tree."""

import pykin_grasp
from pykin_grasp import _core


def test_compiled_core_version_matches_package():
    assert _core.__version__ == pykin_grasp.__version__
