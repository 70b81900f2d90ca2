//! Linear blend skinning of chosen (frame, vertex) pairs, and their signed distance to a box.
//!
//! The body–table collision metric poses only the vertices that can reach the table, in the
//! frames where they can: a few thousand of a 13.7k-vertex mesh per frame, each carried by two
//! or three bones. Gathering those pairs in array code costs more than the arithmetic; here each
//! pair is one short loop over its vertex's non-zero weights.

use rayon::prelude::*;

use crate::error::{GeometryError, GeometryResult};

/// Pairs per rayon task (each ~20 ns of work).
const PAIR_RUN: usize = 4096;

/// Sparse skinning weights as compressed rows: vertex `v` is carried by bones
/// `bones[start[v]..start[v + 1]]` with weights `weights[start[v]..start[v + 1]]`.
pub struct SparseWeights<'a> {
    pub start: &'a [i64],
    pub bones: &'a [i64],
    pub weights: &'a [f64],
}

/// A box: the rigid transform from the world into its frame ([R | t] rows, x_box = R x + t) and
/// its half extents (m).
pub struct BoxFrame {
    pub to_local: [[f64; 4]; 3],
    pub half: [f64; 3],
}

impl BoxFrame {
    /// Signed distance (m, negative inside) of a world point to the box.
    pub fn signed_distance(&self, point: [f64; 3]) -> f64 {
        let mut outside = 0.0;
        let mut largest = f64::NEG_INFINITY;
        for (row, half) in self.to_local.iter().zip(self.half) {
            let local = row[0] * point[0] + row[1] * point[1] + row[2] * point[2] + row[3];
            let excess = local.abs() - half;
            if excess > 0.0 {
                outside += excess * excess;
            }
            largest = largest.max(excess);
        }
        if largest > 0.0 {
            outside.sqrt()
        } else {
            largest
        }
    }
}

fn check_weights(weights: &SparseWeights, vertices: usize, bones: usize) -> GeometryResult<()> {
    let shape = |what, expected, got: String| {
        Err(GeometryError::Shape {
            what,
            expected,
            got,
        })
    };
    if weights.start.len() != vertices + 1 {
        return shape(
            "weight_start",
            "(V + 1,)",
            format!("({},) for V = {vertices}", weights.start.len()),
        );
    }
    if weights.bones.len() != weights.weights.len() {
        return shape(
            "weight_bone and weight",
            "the same length (E,)",
            format!("{} and {}", weights.bones.len(), weights.weights.len()),
        );
    }
    let entries = weights.bones.len() as i64;
    if weights.start[0] != 0
        || weights.start[vertices] != entries
        || weights.start.windows(2).any(|w| w[1] < w[0])
    {
        return shape(
            "weight_start",
            "non-decreasing offsets from 0 to E",
            format!(
                "offsets from {} to {} for E = {entries}",
                weights.start[0], weights.start[vertices]
            ),
        );
    }
    if let Some(bad) = weights
        .bones
        .iter()
        .find(|&&b| b < 0 || b as usize >= bones)
    {
        return shape(
            "weight_bone",
            "bone indices in [0, N)",
            format!("{bad} for N = {bones}"),
        );
    }
    if let Some(index) = weights.weights.iter().position(|w| !w.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "weight",
            index,
            value: weights.weights[index],
        });
    }
    Ok(())
}

/// Skin the vertices `vertex_of[p]` in the frames `frame_of[p]` and measure them against a box.
///
/// Args:
///     rest: (V,) rest vertices, m. weights: their sparse skinning weights.
///     transforms: (C * N,) bone transforms [R | t] as 12 row-major numbers, frame-major: the
///         posed vertex is sum_b w_b (R_b v + t_b).
///     bones: N. frame_of, vertex_of: (P,) the pairs.
///     posed: (P,) out, the posed vertices; distance: (P,) out, their signed distance to `box_frame`.
#[allow(clippy::too_many_arguments)]
pub fn skinned_box_distances(
    rest: &[[f64; 3]],
    weights: &SparseWeights,
    transforms: &[[f64; 12]],
    bones: usize,
    frame_of: &[i64],
    vertex_of: &[i64],
    box_frame: &BoxFrame,
    posed: &mut [[f64; 3]],
    distance: &mut [f64],
) -> GeometryResult<()> {
    check_weights(weights, rest.len(), bones)?;
    if bones == 0 || !transforms.len().is_multiple_of(bones) {
        return Err(GeometryError::Shape {
            what: "transforms",
            expected: "(C, N, 3, 4) with N >= 1",
            got: format!("{} transforms for N = {bones}", transforms.len()),
        });
    }
    let frames = (transforms.len() / bones) as i64;
    let pairs = frame_of.len();
    if vertex_of.len() != pairs || posed.len() != pairs || distance.len() != pairs {
        return Err(GeometryError::Shape {
            what: "frame_of, vertex_of and the outputs",
            expected: "the same length (P,)",
            got: format!(
                "{}, {}, {}, {}",
                pairs,
                vertex_of.len(),
                posed.len(),
                distance.len()
            ),
        });
    }
    if let Some(bad) = frame_of.iter().find(|&&f| f < 0 || f >= frames) {
        return Err(GeometryError::Shape {
            what: "frame_of",
            expected: "frame indices in [0, C)",
            got: format!("{bad} for C = {frames}"),
        });
    }
    if let Some(bad) = vertex_of
        .iter()
        .find(|&&v| v < 0 || v as usize >= rest.len())
    {
        return Err(GeometryError::Shape {
            what: "vertex_of",
            expected: "vertex indices in [0, V)",
            got: format!("{bad} for V = {}", rest.len()),
        });
    }
    crate::coords::check_finite(rest, "rest vertices")?;
    if let Some(index) = transforms.iter().flatten().position(|x| !x.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "transforms",
            index,
            value: transforms[index / 12][index % 12],
        });
    }
    posed
        .par_chunks_mut(PAIR_RUN)
        .zip(distance.par_chunks_mut(PAIR_RUN))
        .enumerate()
        .for_each(|(run, (posed, distance))| {
            let first = run * PAIR_RUN;
            for (offset, (out, out_distance)) in
                posed.iter_mut().zip(distance.iter_mut()).enumerate()
            {
                let (frame, vertex) = (
                    frame_of[first + offset] as usize,
                    vertex_of[first + offset] as usize,
                );
                let v = rest[vertex];
                let mut point = [0.0; 3];
                let entries = weights.start[vertex] as usize..weights.start[vertex + 1] as usize;
                for (&bone, &weight) in weights.bones[entries.clone()]
                    .iter()
                    .zip(&weights.weights[entries])
                {
                    let m = &transforms[frame * bones + bone as usize];
                    for (axis, value) in point.iter_mut().enumerate() {
                        let row = &m[axis * 4..axis * 4 + 4];
                        *value += weight * (row[0] * v[0] + row[1] * v[1] + row[2] * v[2] + row[3]);
                    }
                }
                *out = point;
                *out_distance = box_frame.signed_distance(point);
            }
        });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotation_z(angle: f64, t: [f64; 3]) -> [f64; 12] {
        let (s, c) = angle.sin_cos();
        [c, -s, 0.0, t[0], s, c, 0.0, t[1], 0.0, 0.0, 1.0, t[2]]
    }

    #[test]
    fn blends_the_bones_of_each_vertex() {
        let rest = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
        // vertex 0 on bone 0 alone; vertex 1 half on bone 0, half on bone 1
        let weights = SparseWeights {
            start: &[0, 1, 3],
            bones: &[0, 0, 1],
            weights: &[1.0, 0.5, 0.5],
        };
        let frame0 = [
            rotation_z(0.0, [0.0; 3]),
            rotation_z(std::f64::consts::FRAC_PI_2, [0.0, 0.0, 1.0]),
        ];
        let frame1 = [
            rotation_z(0.0, [0.0, 0.0, 3.0]),
            rotation_z(0.0, [1.0, 0.0, 0.0]),
        ];
        let transforms: Vec<[f64; 12]> = frame0.into_iter().chain(frame1).collect();
        let unit = BoxFrame {
            to_local: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            half: [0.5; 3],
        };
        let (mut posed, mut distance) = (vec![[0.0; 3]; 3], vec![0.0; 3]);
        skinned_box_distances(
            &rest,
            &weights,
            &transforms,
            2,
            &[0, 0, 1],
            &[0, 1, 1],
            &unit,
            &mut posed,
            &mut distance,
        )
        .unwrap();
        assert_eq!(posed[0], [1.0, 0.0, 0.0]);
        // half of (0, 2, 0) and half of the quarter turn of it lifted by 1: (-2, 0, 1)
        let expected = [-1.0, 1.0, 0.5];
        assert!(
            posed[1]
                .iter()
                .zip(expected)
                .all(|(a, b)| (a - b).abs() < 1e-12),
            "{:?}",
            posed[1]
        );
        assert!(
            posed[2]
                .iter()
                .zip([0.5, 2.0, 1.5])
                .all(|(a, b)| (a - b).abs() < 1e-12),
            "{:?}",
            posed[2]
        );
        assert!((distance[0] - 0.5).abs() < 1e-12);
        let outside = ((0.5f64).powi(2) + 0.5f64.powi(2)).sqrt();
        assert!((distance[1] - outside).abs() < 1e-12, "{}", distance[1]);
    }

    #[test]
    fn box_distance_is_negative_inside() {
        let moved = BoxFrame {
            to_local: [
                [1.0, 0.0, 0.0, -1.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            half: [0.5, 1.0, 2.0],
        };
        assert!((moved.signed_distance([1.1, 0.0, 0.0]) + 0.4).abs() < 1e-12);
        assert!((moved.signed_distance([2.0, 0.0, 0.0]) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn refuses_bad_indices_and_weights() {
        let rest = [[0.0; 3]];
        let transforms = [rotation_z(0.0, [0.0; 3])];
        let unit = BoxFrame {
            to_local: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            half: [0.5; 3],
        };
        let run = |weights: &SparseWeights, frame: i64, vertex: i64| {
            let (mut posed, mut distance) = (vec![[0.0; 3]; 1], vec![0.0; 1]);
            skinned_box_distances(
                &rest,
                weights,
                &transforms,
                1,
                &[frame],
                &[vertex],
                &unit,
                &mut posed,
                &mut distance,
            )
        };
        let good = SparseWeights {
            start: &[0, 1],
            bones: &[0],
            weights: &[1.0],
        };
        let bad_bone = SparseWeights {
            start: &[0, 1],
            bones: &[3],
            weights: &[1.0],
        };
        let nan = SparseWeights {
            start: &[0, 1],
            bones: &[0],
            weights: &[f64::NAN],
        };
        assert!(run(&bad_bone, 0, 0).is_err());
        assert!(run(&nan, 0, 0).is_err());
        assert!(run(&good, 1, 0).is_err()); // no frame 1
        assert!(run(&good, 0, -1).is_err());
        assert!(run(&good, 0, 0).is_ok());
    }
}
