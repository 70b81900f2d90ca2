//! Nearest neighbours between point sets: a balanced kd-tree over the reference points.
//!
//! The tree is implicit (node `k` has children `2k + 1` and `2k + 2`, and a node's point range
//! follows from its parent's by halving), so building it is one `select_nth` per level and the
//! points end up stored in leaf order, contiguous for the leaf scans. Queries run in short runs,
//! each starting from the previous query's answer, which is near for coherent query sets.

use parry3d::math::Vector;
use rayon::prelude::*;

use crate::coords::{check_finite, to_vector, Scalar};
use crate::error::{GeometryError, GeometryResult};

const LEAF_POINTS: usize = 8;
const QUERY_RUN: usize = 64;
/// Below this many queries the work is shorter than waking rayon's threads.
const SERIAL_QUERIES: usize = 1024;
const TRAVERSAL_STACK: usize = 64;

pub struct KdTree {
    points: Vec<Vector>,
    original: Vec<u32>,
    split: Vec<f32>,
    axis: Vec<u8>,
}

impl KdTree {
    pub fn build<T: Scalar>(reference: &[[T; 3]]) -> GeometryResult<Self> {
        if reference.is_empty() {
            return Err(GeometryError::EmptyReference);
        }
        if reference.len() >= u32::MAX as usize {
            return Err(GeometryError::Shape {
                what: "reference",
                expected: "(M, 3) with M < 2^32",
                got: format!("({}, 3)", reference.len()),
            });
        }
        check_finite(reference, "reference")?;
        let mut items: Vec<(Vector, u32)> = reference
            .iter()
            .enumerate()
            .map(|(i, p)| (to_vector(p), i as u32))
            .collect();
        let leaves = reference.len().div_ceil(LEAF_POINTS).next_power_of_two();
        let mut split = vec![0f32; 2 * leaves];
        let mut axis = vec![0u8; 2 * leaves];
        let mut work = vec![(0usize, 0usize, items.len())];
        while let Some((node, start, end)) = work.pop() {
            if end - start <= LEAF_POINTS {
                continue;
            }
            let range = &mut items[start..end];
            let (mut lo, mut hi) = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
            for (p, _) in range.iter() {
                lo = lo.min(*p);
                hi = hi.max(*p);
            }
            let extent = hi - lo;
            let a = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let half = range.len() / 2;
            range.select_nth_unstable_by(half, |p, q| p.0[a].total_cmp(&q.0[a]));
            split[node] = range[half].0[a];
            axis[node] = a as u8;
            let mid = start + half;
            work.push((2 * node + 1, start, mid));
            work.push((2 * node + 2, mid, end));
        }
        let (points, original) = items.into_iter().unzip();
        Ok(KdTree {
            points,
            original,
            split,
            axis,
        })
    }

    /// (squared distance, leaf-order slot) of the reference point nearest to `p`, starting the
    /// search from `hint` (any slot is correct; a near one is fast).
    #[inline]
    fn nearest(&self, p: Vector, hint: u32) -> (f32, u32) {
        let mut best_slot = hint;
        let mut best = (self.points[hint as usize] - p).length_squared();
        let mut stack = [(0u32, 0u32, 0u32, 0f32); TRAVERSAL_STACK];
        let mut depth = 0;
        let (mut node, mut start, mut end) = (0usize, 0usize, self.points.len());
        loop {
            if end - start <= LEAF_POINTS {
                for slot in start..end {
                    let d = (self.points[slot] - p).length_squared();
                    if d < best {
                        best = d;
                        best_slot = slot as u32;
                    }
                }
            } else {
                let mid = start + (end - start) / 2;
                let gap = p[self.axis[node] as usize] - self.split[node];
                let (near, far) = if gap < 0.0 {
                    ((2 * node + 1, start, mid), (2 * node + 2, mid, end))
                } else {
                    ((2 * node + 2, mid, end), (2 * node + 1, start, mid))
                };
                let bound = gap * gap;
                if bound < best {
                    stack[depth] = (far.0 as u32, far.1 as u32, far.2 as u32, bound);
                    depth += 1;
                }
                (node, start, end) = near;
                continue;
            }
            loop {
                if depth == 0 {
                    return (best, best_slot);
                }
                depth -= 1;
                let (n, s, e, bound) = stack[depth];
                if bound < best {
                    (node, start, end) = (n as usize, s as usize, e as usize);
                    break;
                }
            }
        }
    }

    /// For each query point, the distance to its nearest reference point and that point's index.
    pub fn query<T: Scalar>(
        &self,
        queries: &[[T; 3]],
        distances: &mut [T],
        indices: &mut [i64],
    ) -> GeometryResult<()> {
        check_finite(queries, "query")?;
        let run = |queries: &[[T; 3]], distances: &mut [T], indices: &mut [i64]| {
            let mut hint = 0;
            for (i, q) in queries.iter().enumerate() {
                let (d2, slot) = self.nearest(to_vector(q), hint);
                hint = slot;
                distances[i] = T::from_f32(d2.sqrt());
                indices[i] = self.original[slot as usize] as i64;
            }
        };
        if queries.len() <= SERIAL_QUERIES {
            run(queries, distances, indices);
        } else {
            queries
                .par_chunks(QUERY_RUN)
                .zip(distances.par_chunks_mut(QUERY_RUN))
                .zip(indices.par_chunks_mut(QUERY_RUN))
                .for_each(|((q, d), i)| run(q, d, i));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force_with_duplicates_and_clusters() {
        let mut state = 7u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f64 / (1u64 << 24) as f64
        };
        let mut reference: Vec<[f64; 3]> = (0..997).map(|_| [uniform(), uniform(), 0.01 * uniform()]).collect();
        reference.extend_from_slice(&reference[..50].to_vec());
        let queries: Vec<[f64; 3]> = (0..3000).map(|_| [uniform() * 1.2 - 0.1, uniform(), uniform() - 0.5]).collect();
        let tree = KdTree::build(&reference).unwrap();
        let mut d = vec![0.0; queries.len()];
        let mut idx = vec![0i64; queries.len()];
        tree.query(&queries, &mut d, &mut idx).unwrap();
        for (k, q) in queries.iter().enumerate() {
            let dist = |r: &[f64; 3]| {
                let v = to_vector(r) - to_vector(q);
                v.length_squared()
            };
            let best = reference.iter().map(dist).fold(f32::MAX, f32::min);
            let got = dist(&reference[idx[k] as usize]);
            assert!(got <= best * (1.0 + 1e-6) + 1e-12, "query {k}: {got} vs {best}");
            assert!((d[k] as f32 - got.sqrt()).abs() < 1e-6);
        }
    }

    #[test]
    fn empty_reference_is_an_error() {
        let empty: Vec<[f32; 3]> = Vec::new();
        assert_eq!(KdTree::build(&empty).err(), Some(GeometryError::EmptyReference));
    }
}
