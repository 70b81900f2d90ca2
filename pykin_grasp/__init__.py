"""pykin-grasp: whole-body grasping motion for digital humans, geometry first.

Stages live in sub-packages named after them (``geometry``, ``body``, ``objects``, ``grasp``,
``data``, ``metrics``, ...). Import the one you need; heavy dependencies load only there.
"""

__version__ = "0.1.0"
