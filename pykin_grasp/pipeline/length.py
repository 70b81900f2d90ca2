"""How many frames a motion gets: the rule T = a + b·distance + c·|turn|, fitted on the data.

The design (``docs/DESIGN.md``, Length) lets the length follow the request: a character that must
walk far or turn round needs longer than one that only reaches. The two features are read from
the two given pose vectors alone:

- distance: horizontal distance from the initial root to the target root, m (the root joint
  moves with the pose translation, so this is ``|t_T[:2] - t_0[:2]|`` for any shape);
- turn: the heading change from the initial root to the target root, radians in [0, π]
  (``rotations.yaw_of_matrix`` of the two root orientations, wrapped).

The coefficients below come from ``examples/fit_length_rule.py`` (least squares on the procedural
dataset, the split it says); rerun it on another dataset and pass the printed ``LengthRule``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from pykin_grasp import rotations

__all__ = ["DEFAULT_LENGTH_RULE", "LengthFeatures", "LengthRule", "length_features"]


@dataclass(frozen=True)
class LengthFeatures:
    """What the length rule reads of one request: distance (m) and |turn| (radians, [0, π])."""

    distance: float
    turn: float


def length_features(initial_X, target_X) -> LengthFeatures:
    """The distance and turn between two pose vectors (D,) (``body.Pose.to_vector`` layout:
    [t (3), root 6D (6), ...]).

    Raises:
        ValueError: not (D >= 9,) vectors, or NaN / Inf in the translation or root.
    """
    initial = torch.as_tensor(initial_X, dtype=torch.float64)
    target = torch.as_tensor(target_X, dtype=torch.float64)
    for name, vector in (("initial_X", initial), ("target_X", target)):
        if vector.dim() != 1 or vector.shape[0] < 9:
            raise ValueError(f"{name} must be a pose vector of shape (D >= 9,), got {tuple(vector.shape)}")
        if not torch.isfinite(vector[:9]).all():
            raise ValueError(f"{name} has NaN or Inf in its translation or root orientation")
    distance = float(torch.linalg.vector_norm(target[:2] - initial[:2]))
    headings = rotations.yaw_of_matrix(rotations.rotation_6d_to_matrix(torch.stack([initial[3:9], target[3:9]])))
    turn = abs(float(rotations.wrap_angle(headings[1] - headings[0])))
    return LengthFeatures(distance=distance, turn=turn)


@dataclass(frozen=True)
class LengthRule:
    """T = round(intercept + per_metre·distance + per_radian·|turn|), clamped to [minimum, maximum].

    Attributes:
        intercept: frames. per_metre: frames per metre of distance. per_radian: frames per
            radian of turn. minimum / maximum: the range T is clamped to (maximum is further
            clamped to the model's ``config.max_length`` by the pipeline).
        r2: the fit's coefficient of determination on the split it names; fitted_on: where
            the coefficients come from (dataset, split, sequences, command).
    """

    intercept: float
    per_metre: float
    per_radian: float
    minimum: int = 30
    maximum: int = 150
    r2: float = float("nan")
    fitted_on: str = ""

    def __post_init__(self):
        for name in ("intercept", "per_metre", "per_radian"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"LengthRule.{name} must be finite, got {getattr(self, name)}")
        if not 2 <= self.minimum <= self.maximum:
            raise ValueError(f"LengthRule needs 2 <= minimum <= maximum, got {self.minimum}, {self.maximum}")

    def describe(self) -> str:
        """The rule as a formula, e.g. "T = 51.32 + 28.06·distance + 12.44·|turn|, in [48, 144]"."""
        return (
            f"T = {self.intercept:.2f} + {self.per_metre:.2f}·distance + {self.per_radian:.2f}·|turn|, "
            f"in [{self.minimum}, {self.maximum}]"
        )

    def frames(self, features: LengthFeatures, max_length: int | None = None) -> int:
        """T for one request; ``max_length``: the model's longest T (clamps the maximum)."""
        upper = self.maximum if max_length is None else min(self.maximum, int(max_length))
        value = self.intercept + self.per_metre * features.distance + self.per_radian * features.turn
        return int(min(max(round(value), self.minimum), upper))


# Fitted by `PYTHONPATH=. python examples/fit_length_rule.py --data /work/runs/data-v2` on the
# train split of the 3000-sequence procedural dataset (2064 sequences, 48..144 frames):
# T = 51.32 + 28.06·distance + 12.44·|turn|, R² 0.728 on train and 0.768 on test (568 sequences);
# distance alone gives R² 0.522.
DEFAULT_LENGTH_RULE = LengthRule(
    intercept=51.324,
    per_metre=28.061,
    per_radian=12.441,
    minimum=48,
    maximum=144,
    r2=0.768,
    fitted_on="/work/runs/data-v2 train (2064 sequences); R² 0.728 train, 0.768 test",
)
