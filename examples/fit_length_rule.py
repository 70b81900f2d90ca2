"""Fit the pipeline's length rule T = a + b·distance + c·|turn| by least squares on a dataset.

    PYTHONPATH=. python examples/fit_length_rule.py --data /work/runs/data-v2

distance: horizontal initial-root-to-target-root distance (m); turn: |heading change| (rad), both
as ``pykin_grasp.pipeline.length_features`` reads them from the first and the target pose vector.
Fits on the train split, reports R² on train and on test, and prints the ``LengthRule`` to paste
into ``pykin_grasp/pipeline/length.py`` (its clamp range: the shortest and longest train sequence).
"""

from __future__ import annotations

import argparse

import numpy as np


def features_and_lengths(dataset) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) [distance, turn] and (N,) frames of every sequence of ``dataset``."""
    from pykin_grasp.pipeline.length import length_features

    rows, lengths = [], []
    for i in range(len(dataset)):
        item = dataset[i]
        features = length_features(item["X"][0], item["target_X"])
        rows.append((features.distance, features.turn))
        lengths.append(int(item["length"]))
    return np.asarray(rows, dtype=np.float64), np.asarray(lengths, dtype=np.float64)


def r_squared(design: np.ndarray, coefficients: np.ndarray, lengths: np.ndarray) -> float:
    residual = lengths - design @ coefficients
    return float(1.0 - residual @ residual / ((lengths - lengths.mean()) @ (lengths - lengths.mean())))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="/work/runs/data-v2", help="a dataset folder (index.json)")
    args = parser.parse_args()

    from pykin_grasp.data import GraspMotionDataset

    train = GraspMotionDataset(args.data, "train")
    test = GraspMotionDataset(args.data, "test")
    x_train, t_train = features_and_lengths(train)
    x_test, t_test = features_and_lengths(test)
    design = np.column_stack([np.ones(len(x_train)), x_train])
    coefficients, *_ = np.linalg.lstsq(design, t_train, rcond=None)
    r2_train = r_squared(design, coefficients, t_train)
    r2_test = r_squared(np.column_stack([np.ones(len(x_test)), x_test]), coefficients, t_test)
    distance_only, *_ = np.linalg.lstsq(design[:, :2], t_train, rcond=None)
    print(f"train {len(train)} sequences, test {len(test)}; frames {int(t_train.min())}..{int(t_train.max())}")
    print(f"distance {x_train[:, 0].min():.2f}..{x_train[:, 0].max():.2f} m, turn {x_train[:, 1].min():.2f}..{x_train[:, 1].max():.2f} rad")
    print(f"T = {coefficients[0]:.2f} + {coefficients[1]:.2f}·distance + {coefficients[2]:.2f}·|turn|")
    print(f"R² train {r2_train:.3f}, test {r2_test:.3f} (distance alone: R² train {r_squared(design[:, :2], distance_only, t_train):.3f})")
    print(
        f"LengthRule(intercept={coefficients[0]:.3f}, per_metre={coefficients[1]:.3f}, per_radian={coefficients[2]:.3f}, "
        f"minimum={int(t_train.min())}, maximum={int(t_train.max())}, r2={r2_test:.3f}, "
        f'fitted_on="{args.data} train ({len(train)} sequences); R² {r2_train:.3f} train, {r2_test:.3f} test")'
    )


if __name__ == "__main__":
    main()
