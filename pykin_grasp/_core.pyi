"""Type stub of the compiled core ``pykin_grasp._core`` (private; use ``pykin_grasp.geometry``)."""

__version__: str
