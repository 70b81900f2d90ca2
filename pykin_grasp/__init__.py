"""pykin-grasp: whole-body grasping motion for digital humans, geometry first.

    import pykin_grasp
    motion = pykin_grasp.generate("mug", placement=pykin_grasp.Placement(distance=1.5, direction=0.5, height=0.8))

Stages live in sub-packages named after them (``geometry``, ``body``, ``objects``, ``grasp``,
``data``, ``model``, ``post``, ``pipeline``, ``metrics``, ...). Import the one you need; heavy
dependencies load only there. ``generate``, ``generate_many``, ``Placement`` and ``GraspRequest``
(from ``pipeline``) are loaded on first use, so ``import pykin_grasp`` stays light.
"""

__version__ = "0.1.0"

_PIPELINE_NAMES = ("generate", "generate_many", "Placement", "GraspRequest", "UnreachedGraspWarning", "BeyondTrainingDataWarning")


def __getattr__(name):
    if name in _PIPELINE_NAMES:
        from pykin_grasp import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'pykin_grasp' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_PIPELINE_NAMES))
