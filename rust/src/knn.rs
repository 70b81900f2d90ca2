//! Nearest neighbours between point sets: a bounding-box tree over the reference points.
//!
//! Built in linear time: the points are radix-sorted along a Morton (Z-order) curve, cut into
//! leaves of consecutive points, and a perfect binary tree of tight boxes is laid over the
//! leaves (heap order, root 1, children 2i and 2i+1). Tight boxes prune far better than
//! kd-tree split planes for query points away from the reference set (the other side of an
//! object), and queries start from the previous query's answer.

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
/// Queries answered together by [`PointTree::nearest_run`].
const GROUP: usize = 16;
/// Beyond this many candidate leaves a run's queries are answered one traversal each.
const MAX_RUN_LEAVES: usize = 64;

pub struct PointTree {
    /// Reference points in Morton order.
    points: Vec<Vector>,
    /// The same points by coordinate, padded to whole leaves with points at infinity, so that a
    /// leaf scan is eight lanes of straight-line arithmetic the compiler vectorises.
    leaf_x: Vec<[f32; LEAF_POINTS]>,
    leaf_y: Vec<[f32; LEAF_POINTS]>,
    leaf_z: Vec<[f32; LEAF_POINTS]>,
    /// Row of each stored point in the caller's reference array.
    original: Vec<u32>,
    /// Heap-ordered boxes (index 0 unused); leaves start at `first_leaf`.
    boxes: Vec<(Vector, Vector)>,
    first_leaf: usize,
}

#[inline(always)]
fn box_distance_squared(lo: Vector, hi: Vector, p: Vector) -> f32 {
    (lo - p).max(p - hi).max(Vector::ZERO).length_squared()
}

/// Smallest lane (plain comparisons: no NaN can occur, and they compile to `minps`).
#[inline(always)]
fn lane_min(d: &[f32; LEAF_POINTS]) -> f32 {
    let mut m = [f32::INFINITY; 4];
    for chunk in d.chunks_exact(4) {
        for k in 0..4 {
            m[k] = if chunk[k] < m[k] { chunk[k] } else { m[k] };
        }
    }
    let a = if m[0] < m[1] { m[0] } else { m[1] };
    let b = if m[2] < m[3] { m[2] } else { m[3] };
    if a < b {
        a
    } else {
        b
    }
}

/// Squared distance between two boxes (0 when they overlap).
#[inline(always)]
fn box_box_distance_squared(lo: Vector, hi: Vector, other_lo: Vector, other_hi: Vector) -> f32 {
    (lo - other_hi)
        .max(other_lo - hi)
        .max(Vector::ZERO)
        .length_squared()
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

    /// Squared distances from `p` to the eight lanes of `leaf` (padding lanes give infinity).
    #[inline(always)]
    fn leaf_distances(&self, leaf: usize, p: Vector) -> [f32; LEAF_POINTS] {
        let (xs, ys, zs) = (&self.leaf_x[leaf], &self.leaf_y[leaf], &self.leaf_z[leaf]);
        let mut d = [0f32; LEAF_POINTS];
        for k in 0..LEAF_POINTS {
            let (dx, dy, dz) = (xs[k] - p.x, ys[k] - p.y, zs[k] - p.z);
            d[k] = dx * dx + dy * dy + dz * dz;
        }
        d
    }

    /// (squared distance, stored slot) of the reference point nearest to `p`, starting the
    /// search from `hint` (any slot is correct; a near one is fast).
    #[inline(always)]
    fn nearest(&self, p: Vector, hint: u32) -> (f32, u32) {
        let mut best_slot = hint;
        let mut best = (self.points[hint as usize] - p).length_squared();
        let mut stack = [(0u32, 0f32); TRAVERSAL_STACK];
        let mut depth = 0;
        let mut node = 1usize;
        loop {
            if node >= self.first_leaf {
                let leaf = node - self.first_leaf;
                let d = self.leaf_distances(leaf, p);
                let nearest = lane_min(&d);
                if nearest < best {
                    best = nearest;
                    let lane = d.iter().position(|&x| x == nearest).unwrap_or(0);
                    best_slot = (leaf * LEAF_POINTS + lane) as u32;
                }
            } else {
                let (left, right) = (2 * node, 2 * node + 1);
                let dl = box_distance_squared(self.boxes[left].0, self.boxes[left].1, p);
                let dr = box_distance_squared(self.boxes[right].0, self.boxes[right].1, p);
                let (near, far, d_near, d_far) = if dl <= dr {
                    (left, right, dl, dr)
                } else {
                    (right, left, dr, dl)
                };
                if d_far < best {
                    stack[depth] = (far as u32, d_far);
                    depth += 1;
                }
                if d_near < best {
                    node = near;
                    continue;
                }
            }
            loop {
                if depth == 0 {
                    return (best, best_slot);
                }
                depth -= 1;
                let (n, bound) = stack[depth];
                if bound < best {
                    node = n as usize;
                    break;
                }
            }
        }
    }

    /// (squared distance, stored slot) of the point of `leaves` nearest to `p`. Each lane keeps
    /// its own minimum and the leaf it came from, so the scan has no horizontal minimum and no
    /// branch per leaf; the lanes are reduced once at the end.
    #[inline(always)]
    fn nearest_among(&self, leaves: &[u32], p: Vector) -> (f32, u32) {
        let mut best = [f32::INFINITY; LEAF_POINTS];
        let mut best_leaf = [leaves[0]; LEAF_POINTS];
        for &leaf in leaves {
            let d = self.leaf_distances(leaf as usize, p);
            for k in 0..LEAF_POINTS {
                let nearer = d[k] < best[k];
                best[k] = if nearer { d[k] } else { best[k] };
                best_leaf[k] = if nearer { leaf } else { best_leaf[k] };
            }
        }
        let mut lane = 0;
        for k in 1..LEAF_POINTS {
            if best[k] < best[lane] {
                lane = k;
            }
        }
        (
            best[lane],
            best_leaf[lane] * LEAF_POINTS as u32 + lane as u32,
        )
    }

    /// Answers a run of consecutive (Morton-ordered, hence close) queries together: the exact
    /// answer of the first bounds every other's by the triangle inequality, the leaves within
    /// that bound of the run's box are gathered by one traversal, and each query then scans just
    /// those leaves, branch-free. Falls back to one traversal per query when the run is spread
    /// too wide for its bound to be selective.
    #[inline(always)]
    fn nearest_run(
        &self,
        queries: &[Vector],
        hint: u32,
        answers: &mut [(f32, u32)],
        leaves: &mut Vec<u32>,
    ) -> u32 {
        let first = self.nearest(queries[0], hint);
        answers[0] = first;
        let (mut lo, mut hi) = (queries[0], queries[0]);
        let mut spread = 0f32;
        for q in &queries[1..] {
            lo = lo.min(*q);
            hi = hi.max(*q);
            spread = spread.max((*q - queries[0]).length());
        }
        let bound = first.0.sqrt() + spread;
        let bound = bound * bound * (1.0 + 1e-6);
        leaves.clear();
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut depth = 1;
        stack[0] = 1;
        while depth > 0 {
            depth -= 1;
            let node = stack[depth] as usize;
            let (blo, bhi) = self.boxes[node];
            // Strict: a leaf exactly at the bound may hold the answer (a distance of zero).
            if box_box_distance_squared(blo, bhi, lo, hi) > bound {
                continue;
            }
            if node >= self.first_leaf {
                leaves.push((node - self.first_leaf) as u32);
                if leaves.len() > MAX_RUN_LEAVES {
                    break;
                }
            } else {
                stack[depth] = 2 * node as u32;
                stack[depth + 1] = 2 * node as u32 + 1;
                depth += 2;
            }
        }
        let mut hint = first.1;
        if leaves.is_empty() || leaves.len() > MAX_RUN_LEAVES {
            for (q, answer) in queries[1..].iter().zip(&mut answers[1..]) {
                *answer = self.nearest(*q, hint);
                hint = answer.1;
            }
            return hint;
        }
        for (q, answer) in queries[1..].iter().zip(&mut answers[1..]) {
            *answer = self.nearest_among(leaves, *q);
            hint = answer.1;
        }
        hint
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
        let mut leaves = Vec::with_capacity(MAX_RUN_LEAVES + 1);
        let mut points = [Vector::ZERO; GROUP];
        for (indices, answers) in indices.chunks(GROUP).zip(answers.chunks_mut(GROUP)) {
            for (p, &i) in points.iter_mut().zip(indices) {
                *p = to_vector(&queries[i as usize]);
            }
            hint = self.nearest_run(&points[..indices.len()], hint, answers, &mut leaves);
        }
    }

    /// [`Self::answer_runs`] compiled for the widest vector unit this CPU has (checked at run
    /// time): the leaf scans are 16 lanes, which fill one AVX-512 register but spill from SSE.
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
