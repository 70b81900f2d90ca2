//! Nearest neighbours between point sets: a bounding-box tree over the reference points.
//!
//! Built in linear time: the points are radix-sorted along a Morton (Z-order) curve, cut into
//! leaves of consecutive points, and a perfect binary tree of tight boxes is laid over the
//! leaves (heap order, root 1, children 2i and 2i+1). Tight boxes prune far better than
//! kd-tree split planes for query points away from the reference set (the other side of an
//! object). Queries go down the tree [`GROUP`] at a time (neighbours along their own Morton
//! curve, one per vector lane), starting from the previous group's answer.

use parry3d::math::Vector;
use rayon::prelude::*;

use crate::coords::{check_finite, to_vector, Scalar};
use crate::error::{GeometryError, GeometryResult};

const LEAF_POINTS: usize = 16;
const QUERY_RUN: usize = 4 * GROUP;
/// Below this many queries the work is shorter than waking rayon's threads.
const SERIAL_QUERIES: usize = 1024;
const TRAVERSAL_STACK: usize = 64;
const MORTON_BITS: u32 = 10;
/// Queries answered together by [`PointTree::nearest_packet`], one per vector lane (one AVX2
/// register of f32). 16 and 32 were slower: a wider packet spreads further and its queries
/// share fewer leaves.
const GROUP: usize = 8;

pub struct PointTree {
    /// Reference points in Morton order.
    points: Vec<Vector>,
    /// The same points by coordinate, padded to whole leaves with points at infinity (never
    /// nearer than a real point).
    leaf_x: Vec<[f32; LEAF_POINTS]>,
    leaf_y: Vec<[f32; LEAF_POINTS]>,
    leaf_z: Vec<[f32; LEAF_POINTS]>,
    /// Row of each stored point in the caller's reference array.
    original: Vec<u32>,
    /// Heap-ordered boxes (index 0 unused); leaves start at `first_leaf`.
    boxes: Vec<(Vector, Vector)>,
    first_leaf: usize,
}

/// Spreads the low 10 bits of `v` so that two zero bits separate each.
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x30000ff;
    x = (x | (x << 8)) & 0x300f00f;
    x = (x | (x << 4)) & 0x30c30c3;
    (x | (x << 2)) & 0x9249249
}

/// Orders `keys` (30-bit codes) by LSD radix sort, three passes of 10 bits; returns the
/// permutation. Linear time, and stable, so equal codes keep their input order.
fn radix_order(keys: &[u32]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..keys.len() as u32).collect();
    let mut scratch = vec![0u32; keys.len()];
    let mut counts = [0usize; 1 << MORTON_BITS];
    for pass in 0..3 {
        let shift = pass * MORTON_BITS;
        let digit = |i: u32| ((keys[i as usize] >> shift) & ((1 << MORTON_BITS) - 1)) as usize;
        counts.fill(0);
        for &i in &order {
            counts[digit(i)] += 1;
        }
        let mut total = 0;
        for c in counts.iter_mut() {
            let n = *c;
            *c = total;
            total += n;
        }
        for &i in &order {
            let d = digit(i);
            scratch[counts[d]] = i;
            counts[d] += 1;
        }
        std::mem::swap(&mut order, &mut scratch);
    }
    order
}

impl PointTree {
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
        let original = radix_order(&morton_codes(reference));
        let points: Vec<Vector> = original
            .iter()
            .map(|&i| to_vector(&reference[i as usize]))
            .collect();

        let leaves = points.len().div_ceil(LEAF_POINTS);
        let first_leaf = leaves.next_power_of_two();
        // Padding leaves keep an empty (inverted) box, which no query ever enters.
        let empty = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
        let mut boxes = vec![empty; 2 * first_leaf];
        for (leaf, chunk) in points.chunks(LEAF_POINTS).enumerate() {
            let b = &mut boxes[first_leaf + leaf];
            for p in chunk {
                b.0 = b.0.min(*p);
                b.1 = b.1.max(*p);
            }
        }
        for node in (1..first_leaf).rev() {
            let (l, r) = (boxes[2 * node], boxes[2 * node + 1]);
            boxes[node] = (l.0.min(r.0), l.1.max(r.1));
        }
        let far = [f32::INFINITY; LEAF_POINTS];
        let (mut leaf_x, mut leaf_y, mut leaf_z) =
            (vec![far; leaves], vec![far; leaves], vec![far; leaves]);
        for (slot, p) in points.iter().enumerate() {
            let (leaf, lane) = (slot / LEAF_POINTS, slot % LEAF_POINTS);
            leaf_x[leaf][lane] = p.x;
            leaf_y[leaf][lane] = p.y;
            leaf_z[leaf][lane] = p.z;
        }
        Ok(PointTree {
            points,
            leaf_x,
            leaf_y,
            leaf_z,
            original,
            boxes,
            first_leaf,
        })
    }

    /// (squared distance, stored slot) of the reference points nearest to [`GROUP`] queries at
    /// once (close together: consecutive along a Morton curve). One traversal enters a node if
    /// it may hold something nearer for any query; a leaf's points are compared with all
    /// queries at once, one query per vector lane, without branches.
    #[inline(always)]
    fn nearest_packet(&self, queries: &[Vector; GROUP], hint: u32) -> [(f32, u32); GROUP] {
        let qx: [f32; GROUP] = std::array::from_fn(|k| queries[k].x);
        let qy: [f32; GROUP] = std::array::from_fn(|k| queries[k].y);
        let qz: [f32; GROUP] = std::array::from_fn(|k| queries[k].z);
        let start = self.points[hint as usize];
        let mut best: [f32; GROUP] = std::array::from_fn(|k| (start - queries[k]).length_squared());
        let mut best_slot = [hint; GROUP];
        let box_hit = |(lo, hi): (Vector, Vector), best: &[f32; GROUP]| {
            let mut hit = false;
            let mut nearest = f32::INFINITY;
            for k in 0..GROUP {
                let gx = (lo.x - qx[k]).max(qx[k] - hi.x).max(0.0);
                let gy = (lo.y - qy[k]).max(qy[k] - hi.y).max(0.0);
                let gz = (lo.z - qz[k]).max(qz[k] - hi.z).max(0.0);
                let d = gx * gx + gy * gy + gz * gz;
                hit |= d < best[k];
                nearest = nearest.min(d);
            }
            (hit, nearest)
        };
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut depth = 0;
        let mut node = 1usize;
        loop {
            if node >= self.first_leaf {
                let leaf = node - self.first_leaf;
                let (xs, ys, zs) = (&self.leaf_x[leaf], &self.leaf_y[leaf], &self.leaf_z[leaf]);
                for lane in 0..LEAF_POINTS {
                    let slot = (leaf * LEAF_POINTS + lane) as u32;
                    for k in 0..GROUP {
                        let (dx, dy, dz) = (xs[lane] - qx[k], ys[lane] - qy[k], zs[lane] - qz[k]);
                        let d = dx * dx + dy * dy + dz * dz;
                        let nearer = d < best[k];
                        best[k] = if nearer { d } else { best[k] };
                        best_slot[k] = if nearer { slot } else { best_slot[k] };
                    }
                }
            } else {
                let (left, right) = (2 * node, 2 * node + 1);
                let (hit_left, near_left) = box_hit(self.boxes[left], &best);
                let (hit_right, near_right) = box_hit(self.boxes[right], &best);
                let (near, far, hit_near, hit_far) = if near_left <= near_right {
                    (left, right, hit_left, hit_right)
                } else {
                    (right, left, hit_right, hit_left)
                };
                if hit_far {
                    stack[depth] = far as u32;
                    depth += 1;
                }
                if hit_near {
                    node = near;
                    continue;
                }
            }
            loop {
                if depth == 0 {
                    return std::array::from_fn(|k| (best[k], best_slot[k]));
                }
                depth -= 1;
                let candidate = stack[depth] as usize;
                if box_hit(self.boxes[candidate], &best).0 {
                    node = candidate;
                    break;
                }
            }
        }
    }

    /// Answers `queries[indices]` into `answers`, [`GROUP`] at a time.
    #[inline(always)]
    fn answer_runs<T: Scalar>(
        &self,
        queries: &[[T; 3]],
        indices: &[u32],
        answers: &mut [(f32, u32)],
    ) {
        let mut hint = 0;
        let mut points = [Vector::ZERO; GROUP];
        for (indices, answers) in indices.chunks(GROUP).zip(answers.chunks_mut(GROUP)) {
            for (p, &i) in points.iter_mut().zip(indices) {
                *p = to_vector(&queries[i as usize]);
            }
            // A short last group repeats its last point in the spare lanes.
            for k in indices.len()..GROUP {
                points[k] = points[indices.len() - 1];
            }
            let packet = self.nearest_packet(&points, hint);
            answers.copy_from_slice(&packet[..indices.len()]);
            hint = packet[indices.len() - 1].1;
        }
    }

    /// [`Self::answer_runs`] compiled for the widest vector unit this CPU has (checked at run
    /// time): the lanes fit one AVX2 register but take two SSE ones.
    fn answer_runs_dispatch<T: Scalar>(
        &self,
        queries: &[[T; 3]],
        indices: &[u32],
        answers: &mut [(f32, u32)],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            unsafe fn avx512<T: Scalar>(
                tree: &PointTree,
                q: &[[T; 3]],
                i: &[u32],
                a: &mut [(f32, u32)],
            ) {
                tree.answer_runs(q, i, a)
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2<T: Scalar>(
                tree: &PointTree,
                q: &[[T; 3]],
                i: &[u32],
                a: &mut [(f32, u32)],
            ) {
                tree.answer_runs(q, i, a)
            }
            // SAFETY: each variant runs only on a CPU that reports the features it was built for.
            unsafe {
                if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512vl") {
                    return avx512(self, queries, indices, answers);
                }
                if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                    return avx2(self, queries, indices, answers);
                }
            }
        }
        self.answer_runs(queries, indices, answers)
    }

    /// For each query point, the distance to its nearest reference point and that point's index.
    pub fn query<T: Scalar>(
        &self,
        queries: &[[T; 3]],
        distances: &mut [T],
        indices: &mut [i64],
    ) -> GeometryResult<()> {
        check_finite(queries, "query")?;
        if queries.is_empty() {
            return Ok(());
        }
        // Answer the queries along their own Morton curve, so that each starts from the answer
        // of a near neighbour; write the answers back in the caller's order afterwards.
        let order = radix_order(&morton_codes(queries));
        let mut answers = vec![(0f32, 0u32); queries.len()];
        let run = |indices: &[u32], answers: &mut [(f32, u32)]| {
            self.answer_runs_dispatch(queries, indices, answers)
        };
        if queries.len() <= SERIAL_QUERIES {
            run(&order, &mut answers);
        } else {
            order
                .par_chunks(QUERY_RUN)
                .zip(answers.par_chunks_mut(QUERY_RUN))
                .for_each(|(indices, answers)| run(indices, answers));
        }
        for (&i, &(d2, slot)) in order.iter().zip(&answers) {
            distances[i as usize] = T::from_f32(d2.sqrt());
            indices[i as usize] = self.original[slot as usize] as i64;
        }
        Ok(())
    }
}

/// 30-bit Morton codes of points over their own bounding box.
fn morton_codes<T: Scalar>(points: &[[T; 3]]) -> Vec<u32> {
    let (mut lo, mut hi) = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
    for p in points {
        let p = to_vector(p);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let cells = ((1u32 << MORTON_BITS) - 1) as f32;
    let scale = Vector::splat(cells) / (hi - lo).max(Vector::splat(f32::MIN_POSITIVE));
    points
        .iter()
        .map(|p| {
            let q = ((to_vector(p) - lo) * scale).min(Vector::splat(cells));
            spread_bits(q.x as u32)
                | (spread_bits(q.y as u32) << 1)
                | (spread_bits(q.z as u32) << 2)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force_with_duplicates_and_clusters() {
        let mut state = 7u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f64 / (1u64 << 24) as f64
        };
        let mut reference: Vec<[f64; 3]> = (0..997)
            .map(|_| [uniform(), uniform(), 0.01 * uniform()])
            .collect();
        reference.extend_from_slice(&reference[..50].to_vec());
        let queries: Vec<[f64; 3]> = (0..3000)
            .map(|_| [uniform() * 1.2 - 0.1, uniform(), uniform() - 0.5])
            .collect();
        let tree = PointTree::build(&reference).unwrap();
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
            assert!(
                got <= best * (1.0 + 1e-6) + 1e-12,
                "query {k}: {got} vs {best}"
            );
            assert!((d[k] as f32 - got.sqrt()).abs() < 1e-6);
        }
    }

    #[test]
    fn empty_reference_is_an_error() {
        let empty: Vec<[f32; 3]> = Vec::new();
        assert_eq!(
            PointTree::build(&empty).err(),
            Some(GeometryError::EmptyReference)
        );
    }
}

#[cfg(test)]
mod run_tests {
    use super::*;

    #[test]
    fn coincident_queries_and_reference_points_are_answered() {
        let reference = [[0.0f32, 0.0, 0.0]];
        let queries = vec![[0.0f32, 0.0, 0.0]; 40];
        let mut d = vec![1.0f32; 40];
        let mut i = vec![7i64; 40];
        PointTree::build(&reference)
            .unwrap()
            .query(&queries, &mut d, &mut i)
            .unwrap();
        assert!(d.iter().all(|&x| x == 0.0) && i.iter().all(|&x| x == 0));
    }
}
