//! Nearest neighbours between point sets: a 16-wide bounding-box tree over the reference points.
//!
//! Built in linear time: the points are radix-sorted along a Morton (Z-order) curve and cut into
//! leaves of 16 consecutive points; every 16 consecutive leaves get a node holding their 16
//! boxes side by side, every 16 such nodes a node above, up to a single root. Tight boxes prune
//! far better than kd-tree split planes for query points away from the reference set (the other
//! side of an object).
//!
//! Queries are answered along their own Morton curve, 16 neighbours at a time (on AVX-512
//! CPUs): the previous answer, a reference point, bounds the distance of every query of the
//! group; one walk down the tree with the group's box collects the leaves that could hold a
//! nearer point for any of them (about 14 leaves for points on a mug against a hand's 775
//! vertices, 34 the other way); then each query tests just those leaves' boxes against its own
//! bound and scans the ones that pass, 16 points per instruction, into a running minimum per
//! lane. That is independent work the CPU overlaps, where a tree descent per query is a chain of
//! dependent minimum-and-branch steps (it measured 2-3x slower). Groups too spread out for
//! [`GROUP_LEAVES`] leaves descend per query, nearest box first. CPUs without AVX-512 run the
//! same algorithm written over 16-lane arrays (the compiler picks their vectors).
//!
//! [`chamfer`] answers both directions between two sets: each is sorted and built once and its
//! tree order serves directly as the other's query order.

use parry3d::math::Vector;
use rayon::prelude::*;

use crate::coords::{check_finite, to_vector, Scalar};
use crate::error::{GeometryError, GeometryResult};

/// Points per leaf and children per node: one AVX-512 register of f32.
const WIDTH: usize = 16;
/// Levels of nodes a tree of fewer than 2^32 points can need (16^8 = 2^32).
const MAX_LEVELS: usize = 8;
/// Queries per rayon task.
const QUERY_RUN: usize = 512;
/// Below this many queries the work (~50 ns each) is shorter than waking rayon's threads.
const SERIAL_QUERIES: usize = 8192;
const MORTON_BITS: u32 = 10;
/// Most leaves a group of queries scans together; a group needing more goes one query at a time.
const GROUP_LEAVES: usize = 128;
const CANDIDATES: usize = GROUP_LEAVES + WIDTH;

type Lanes = [f32; WIDTH];

/// The boxes of a node's 16 children, by coordinate. Missing children have an empty box
/// (lower corner at +inf, upper at -inf): its distance is +inf, so it is never entered.
#[derive(Clone, Copy)]
struct WideNode {
    lo: [Lanes; 3],
    hi: [Lanes; 3],
}

impl WideNode {
    const EMPTY: WideNode = WideNode {
        lo: [[f32::INFINITY; WIDTH]; 3],
        hi: [[f32::NEG_INFINITY; WIDTH]; 3],
    };

    fn set(&mut self, lane: usize, (lo, hi): (Vector, Vector)) {
        for (axis, (l, h)) in [(lo.x, hi.x), (lo.y, hi.y), (lo.z, hi.z)].into_iter().enumerate() {
            self.lo[axis][lane] = l;
            self.hi[axis][lane] = h;
        }
    }
}

pub struct PointTree {
    /// Reference points in Morton order.
    points: Vec<Vector>,
    /// The same points by coordinate, 16 to a leaf, the last leaf padded with points at
    /// infinity (never nearer than a real point).
    leaf_x: Vec<Lanes>,
    leaf_y: Vec<Lanes>,
    leaf_z: Vec<Lanes>,
    /// Row of each stored point in the caller's reference array.
    original: Vec<u32>,
    /// `levels[0]` holds the nodes over the leaves (node `j` covers leaves `16 j .. 16 j + 15`),
    /// `levels[k]` the nodes over `levels[k - 1]`; the last level is the root alone.
    levels: Vec<Vec<WideNode>>,
}

/// Comparisons instead of `f32::min`/`max`, whose NaN rules cost extra instructions per lane
/// (no NaN reaches here: inputs are checked finite, and padding is +-inf, never inf - inf).
#[inline(always)]
fn min(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}
#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// The smallest of the lanes, by halving (a few vector operations, not a chain of 15).
#[inline(always)]
fn lanes_min(values: &Lanes) -> f32 {
    let mut a = *values;
    let mut width = WIDTH / 2;
    while width > 0 {
        for k in 0..width {
            a[k] = min(a[k], a[k + width]);
        }
        width /= 2;
    }
    a[0]
}

/// Bit `k` set where `test(values[k])`.
#[inline(always)]
fn lanes_mask(values: &Lanes, test: impl Fn(f32) -> bool) -> u32 {
    let mut mask = 0u32;
    for (k, v) in values.iter().enumerate() {
        mask |= (test(*v) as u32) << k;
    }
    mask
}

/// The first lane holding `value` (which one of the lanes must hold).
#[inline(always)]
fn first_lane_equal(values: &Lanes, value: f32) -> usize {
    let mut mask = 0u32;
    for (k, v) in values.iter().enumerate() {
        mask |= ((*v == value) as u32) << k;
    }
    mask.trailing_zeros() as usize
}

/// `SPREAD[v]` is `v`'s 10 bits with two zero bits between each (bit k moves to bit 3k).
static SPREAD: [u32; 1 << MORTON_BITS] = {
    let mut table = [0u32; 1 << MORTON_BITS];
    let mut v = 0;
    while v < table.len() {
        let mut bit = 0;
        while bit < MORTON_BITS {
            table[v] |= ((v as u32 >> bit) & 1) << (3 * bit);
            bit += 1;
        }
        v += 1;
    }
    table
};

/// Orders `keys` (30-bit codes) by LSD radix sort, three passes of 10 bits over (key, row)
/// pairs (one counting pass for all three digits first); returns the permutation. Linear
/// time, and stable, so equal codes keep their input order.
pub fn radix_order(keys: &[u32]) -> Vec<u32> {
    const DIGITS: usize = 1 << MORTON_BITS;
    let digit = |pair: u64, pass: u32| ((pair >> (32 + pass * MORTON_BITS)) as usize) & (DIGITS - 1);
    let mut pairs: Vec<u64> = keys.iter().enumerate().map(|(i, &k)| (u64::from(k) << 32) | i as u64).collect();
    let mut scratch = vec![0u64; pairs.len()];
    let mut counts = [[0usize; DIGITS]; 3];
    for &pair in &pairs {
        for pass in 0..3 {
            counts[pass as usize][digit(pair, pass)] += 1;
        }
    }
    for pass in 0..3 {
        let counts = &mut counts[pass as usize];
        if counts.contains(&pairs.len()) {
            continue; // every key has the same digit here: the pass would not move anything
        }
        let mut total = 0;
        for c in counts.iter_mut() {
            (*c, total) = (total, total + *c);
        }
        for &pair in &pairs {
            let d = digit(pair, pass);
            scratch[counts[d]] = pair;
            counts[d] += 1;
        }
        std::mem::swap(&mut pairs, &mut scratch);
    }
    pairs.into_iter().map(|pair| pair as u32).collect()
}

/// The leaves a group of queries has to scan, with their boxes by coordinate (lo x, y, z,
/// hi x, y, z) 16 to a block, the last block padded with empty boxes. Reused from group to
/// group (no allocation per group).
struct GroupCandidates {
    leaves: [u32; CANDIDATES],
    boxes: [[f32; CANDIDATES]; 6],
    count: usize,
    /// The walk's stack of (level, node).
    pending: Vec<(usize, usize)>,
}

/// Mask of `node`'s children whose box comes within squared distance `bound` of the box
/// `lo..hi`.
#[inline(always)]
fn near_children(node: &WideNode, lo: [f32; 3], hi: [f32; 3], bound: f32) -> u32 {
    let mut d = [0.0f32; WIDTH];
    for axis in 0..3 {
        for (k, d) in d.iter_mut().enumerate() {
            let gap = max(max(node.lo[axis][k] - hi[axis], lo[axis] - node.hi[axis][k]), 0.0);
            *d += gap * gap;
        }
    }
    lanes_mask(&d, |x| x <= bound)
}

impl GroupCandidates {
    fn new() -> Self {
        GroupCandidates {
            leaves: [0; CANDIDATES],
            boxes: [[0.0; CANDIDATES]; 6],
            count: 0,
            pending: Vec::with_capacity(WIDTH * MAX_LEVELS),
        }
    }

    /// Blocks of 16 candidates.
    fn blocks(&self) -> usize {
        self.count.div_ceil(WIDTH)
    }

    /// Collects the leaves of `tree` whose box comes within the group's bound of the group's
    /// box -- the bound being the farthest query's distance to `anchor`, a reference point, so
    /// that every point nearer to some query than `anchor` is in a collected leaf. False when
    /// more than [`GROUP_LEAVES`] leaves qualify (the group is left to per-query descents).
    ///
    /// `near_children(node, group_lo, group_hi, bound)` is the mask of the node's children whose
    /// squared box-to-box distance is at most `bound`: [`near_children`], or the caller's
    /// vector version of it.
    #[inline(always)]
    fn collect(
        &mut self,
        tree: &PointTree,
        group: &[Vector],
        anchor: Vector,
        near_children: impl Fn(&WideNode, [f32; 3], [f32; 3], f32) -> u32,
    ) -> bool {
        let (mut lo, mut hi) = (group[0], group[0]);
        let mut bound = 0.0f32;
        for q in group {
            (lo, hi) = (lo.min(*q), hi.max(*q));
            bound = max(bound, (*q - anchor).length_squared());
        }
        let (glo, ghi) = ([lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]);
        self.count = 0;
        self.pending.clear();
        self.pending.push((tree.levels.len() - 1, 0));
        while let Some((level, node)) = self.pending.pop() {
            let wide = &tree.levels[level][node];
            let mut near = near_children(wide, glo, ghi, bound);
            if level == 0 && self.count + near.count_ones() as usize > GROUP_LEAVES {
                return false;
            }
            while near != 0 {
                let lane = near.trailing_zeros() as usize;
                near &= near - 1;
                let child = node * WIDTH + lane;
                if level == 0 {
                    self.leaves[self.count] = child as u32;
                    for axis in 0..3 {
                        self.boxes[axis][self.count] = wide.lo[axis][lane];
                        self.boxes[3 + axis][self.count] = wide.hi[axis][lane];
                    }
                    self.count += 1;
                } else {
                    self.pending.push((level - 1, child));
                }
            }
        }
        let (count, padded) = (self.count, self.blocks() * WIDTH);
        let (lows, highs) = self.boxes.split_at_mut(3);
        for (low, high) in lows.iter_mut().zip(highs) {
            low[count..padded].fill(f32::INFINITY);
            high[count..padded].fill(f32::NEG_INFINITY);
        }
        true
    }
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
        let (original, points) = morton_sorted(reference);

        let leaves = points.len().div_ceil(WIDTH);
        let far = [f32::INFINITY; WIDTH];
        let (mut leaf_x, mut leaf_y, mut leaf_z) =
            (vec![far; leaves], vec![far; leaves], vec![far; leaves]);
        for (slot, p) in points.iter().enumerate() {
            let (leaf, lane) = (slot / WIDTH, slot % WIDTH);
            leaf_x[leaf][lane] = p.x;
            leaf_y[leaf][lane] = p.y;
            leaf_z[leaf][lane] = p.z;
        }
        let mut boxes: Vec<(Vector, Vector)> = points
            .chunks(WIDTH)
            .map(|chunk| {
                chunk.iter().fold(
                    (Vector::splat(f32::INFINITY), Vector::splat(f32::NEG_INFINITY)),
                    |(lo, hi), p| (lo.min(*p), hi.max(*p)),
                )
            })
            .collect();
        let mut levels = Vec::new();
        loop {
            let nodes = boxes.len().div_ceil(WIDTH);
            let mut level = vec![WideNode::EMPTY; nodes];
            for (child, &b) in boxes.iter().enumerate() {
                level[child / WIDTH].set(child % WIDTH, b);
            }
            levels.push(level);
            if nodes == 1 {
                break;
            }
            boxes = boxes
                .chunks(WIDTH)
                .map(|chunk| {
                    chunk.iter().fold(
                        (Vector::splat(f32::INFINITY), Vector::splat(f32::NEG_INFINITY)),
                        |(lo, hi), b| (lo.min(b.0), hi.max(b.1)),
                    )
                })
                .collect();
        }
        debug_assert!(levels.len() <= MAX_LEVELS);
        Ok(PointTree { points, leaf_x, leaf_y, leaf_z, original, levels })
    }

    /// Squared distances from `q` to a node's 16 child boxes (0 inside a box).
    #[inline(always)]
    fn box_distances(node: &WideNode, q: Vector) -> Lanes {
        let mut d = [0.0; WIDTH];
        for (axis, c) in [q.x, q.y, q.z].into_iter().enumerate() {
            let (lo, hi) = (&node.lo[axis], &node.hi[axis]);
            for k in 0..WIDTH {
                let gap = max(max(lo[k] - c, c - hi[k]), 0.0);
                d[k] += gap * gap;
            }
        }
        d
    }

    /// Squared distances from `q` to a leaf's 16 points.
    #[inline(always)]
    fn point_distances(&self, leaf: usize, q: Vector) -> Lanes {
        let (xs, ys, zs) = (&self.leaf_x[leaf], &self.leaf_y[leaf], &self.leaf_z[leaf]);
        let mut d = [0.0; WIDTH];
        for k in 0..WIDTH {
            let (dx, dy, dz) = (xs[k] - q.x, ys[k] - q.y, zs[k] - q.z);
            d[k] = dx * dx + dy * dy + dz * dz;
        }
        d
    }

    /// (squared distance, stored slot) of the reference point nearest to `q`, starting from
    /// the stored point `hint`. Depth first, nearest child first; each level keeps its node's
    /// box distances, a visited child's set to +inf.
    #[inline(always)]
    fn nearest(&self, q: Vector, hint: u32) -> (f32, u32) {
        let mut best = (self.points[hint as usize] - q).length_squared();
        let mut best_slot = hint;
        let top = self.levels.len() - 1;
        let mut distances = [[0.0f32; WIDTH]; MAX_LEVELS];
        let mut nodes = [0usize; MAX_LEVELS];
        distances[top] = Self::box_distances(&self.levels[top][0], q);
        let mut level = top;
        loop {
            let nearest = lanes_min(&distances[level]);
            if nearest < best {
                let lane = first_lane_equal(&distances[level], nearest);
                distances[level][lane] = f32::INFINITY;
                let child = nodes[level] * WIDTH + lane;
                if level == 0 {
                    let d = self.point_distances(child, q);
                    let closest = lanes_min(&d);
                    if closest < best {
                        best = closest;
                        best_slot = (child * WIDTH + first_lane_equal(&d, closest)) as u32;
                    }
                } else {
                    level -= 1;
                    nodes[level] = child;
                    distances[level] = Self::box_distances(&self.levels[level][child], q);
                }
            } else if level == top {
                return (best, best_slot);
            } else {
                level += 1;
            }
        }
    }

    /// Answers `queries` (in Morton order) into `answers` with the fastest kernel this CPU runs
    /// (checked at run time): the AVX-512 one, else the portable one compiled for AVX2 (about
    /// 2.4x slower here: its lane masks compile to byte extracts), else for the baseline.
    fn answer_run_dispatch(&self, queries: &[Vector], answers: &mut [(f32, u32)]) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn avx512(tree: &PointTree, q: &[Vector], a: &mut [(f32, u32)]) {
                // SAFETY: this function only runs where AVX-512F is available.
                unsafe { tree.answer_groups_avx512(q, a) }
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(tree: &PointTree, q: &[Vector], a: &mut [(f32, u32)]) {
                tree.answer_groups(q, a)
            }

            // SAFETY: each variant runs only on a CPU that reports the features it was built for.
            unsafe {
                if is_x86_feature_detected!("avx512f") {
                    return avx512(self, queries, answers);
                }
                if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                    return avx2(self, queries, answers);
                }
            }
        }
        self.answer_groups(queries, answers)
    }

    /// (squared distance, stored slot) of the nearest reference point of each of `queries`,
    /// which are in Morton order; long runs are split over rayon's threads.
    fn answer(&self, queries: &[Vector]) -> Vec<(f32, u32)> {
        let mut answers = vec![(0f32, 0u32); queries.len()];
        if queries.len() <= SERIAL_QUERIES {
            self.answer_run_dispatch(queries, &mut answers);
        } else {
            queries
                .par_chunks(QUERY_RUN)
                .zip(answers.par_chunks_mut(QUERY_RUN))
                .for_each(|(queries, answers)| self.answer_run_dispatch(queries, answers));
        }
        answers
    }

    /// Writes `answers` (for the queries whose caller rows are `rows`) as distances and the
    /// caller's reference rows.
    fn write_answers<T: Scalar>(&self, answers: &[(f32, u32)], rows: &[u32], distances: &mut [T], indices: &mut [i64]) {
        for (&row, &(d2, slot)) in rows.iter().zip(answers) {
            distances[row as usize] = T::from_f32(d2.sqrt());
            indices[row as usize] = self.original[slot as usize] as i64;
        }
    }

    /// [`Self::answer_groups_avx512`] written over 16-lane arrays, for any CPU: the compiler
    /// turns the lane loops into whatever vectors it has (two AVX2 registers, four NEON ones).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
    fn answer_groups(&self, queries: &[Vector], answers: &mut [(f32, u32)]) {
        let mut candidates = GroupCandidates::new();
        let mut hint = 0;
        for (group, answers) in queries.chunks(WIDTH).zip(answers.chunks_mut(WIDTH)) {
            let first_slot = hint;
            let anchor = self.points[first_slot as usize];
            if !candidates.collect(self, group, anchor, near_children) {
                for (q, answer) in group.iter().zip(answers.iter_mut()) {
                    *answer = self.nearest(*q, hint);
                    hint = answer.1;
                }
                continue;
            }
            for (q, answer) in group.iter().zip(answers.iter_mut()) {
                let qc = [q.x, q.y, q.z];
                let start = (*q - anchor).length_squared();
                let mut nearest = [start; WIDTH];
                let mut nearest_leaf = [u32::MAX; WIDTH];
                for block in 0..candidates.blocks() {
                    let mut d = [0.0f32; WIDTH];
                    for axis in 0..3 {
                        let boxes = &candidates.boxes;
                        let (blo, bhi) = (&boxes[axis][block * WIDTH..][..WIDTH], &boxes[3 + axis][block * WIDTH..][..WIDTH]);
                        for k in 0..WIDTH {
                            let gap = max(max(blo[k] - qc[axis], qc[axis] - bhi[k]), 0.0);
                            d[k] += gap * gap;
                        }
                    }
                    let mut near = lanes_mask(&d, |x| x < start);
                    while near != 0 {
                        let leaf = candidates.leaves[block * WIDTH + near.trailing_zeros() as usize] as usize;
                        near &= near - 1;
                        let d = self.point_distances(leaf, *q);
                        for k in 0..WIDTH {
                            let nearer = d[k] < nearest[k];
                            nearest[k] = if nearer { d[k] } else { nearest[k] };
                            nearest_leaf[k] = if nearer { leaf as u32 } else { nearest_leaf[k] };
                        }
                    }
                }
                let best = lanes_min(&nearest);
                let lane = first_lane_equal(&nearest, best);
                // A lane never beaten keeps the anchor point.
                *answer = if nearest_leaf[lane] == u32::MAX {
                    (best, first_slot)
                } else {
                    (best, nearest_leaf[lane] * WIDTH as u32 + lane as u32)
                };
            }
            hint = answers[answers.len() - 1].1;
        }
    }

    /// Answers `queries` (in Morton order) in groups of 16 neighbours: the previous answer (a
    /// reference point) bounds every query of the group, [`GroupCandidates::collect`] finds the
    /// leaves that may hold a nearer point for any of them, and each query then box-tests those
    /// leaves against its own bound and scans the ones that pass, 16 points per instruction,
    /// into one running minimum per lane -- independent work the CPU overlaps, instead of a
    /// query's chain of dependent steps down the tree.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    unsafe fn answer_groups_avx512(&self, queries: &[Vector], answers: &mut [(f32, u32)]) {
        use std::arch::x86_64::*;
        // [`near_children`] in one register per coordinate (the portable loops measured 5-10 %
        // slower over the whole chamfer).
        let near_children_avx512 = |node: &WideNode, lo: [f32; 3], hi: [f32; 3], bound: f32| {
            let mut d = _mm512_setzero_ps();
            for axis in 0..3 {
                // SAFETY: each row is 16 contiguous f32.
                let (clo, chi) = unsafe { (_mm512_loadu_ps(node.lo[axis].as_ptr()), _mm512_loadu_ps(node.hi[axis].as_ptr())) };
                let gap = _mm512_max_ps(
                    _mm512_max_ps(_mm512_sub_ps(clo, _mm512_set1_ps(hi[axis])), _mm512_sub_ps(_mm512_set1_ps(lo[axis]), chi)),
                    _mm512_setzero_ps(),
                );
                d = _mm512_fmadd_ps(gap, gap, d);
            }
            u32::from(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(d, _mm512_set1_ps(bound)))
        };
        let mut candidates = GroupCandidates::new();
        let mut hint = 0;
        for (group, answers) in queries.chunks(WIDTH).zip(answers.chunks_mut(WIDTH)) {
            let first_slot = hint;
            let anchor = self.points[first_slot as usize];
            if !candidates.collect(self, group, anchor, near_children_avx512) {
                for (q, answer) in group.iter().zip(answers.iter_mut()) {
                    // SAFETY: the CPU supports AVX-512F (this function's contract).
                    *answer = unsafe { self.nearest_avx512(*q, hint) };
                    hint = answer.1;
                }
                continue;
            }
            for (q, answer) in group.iter().zip(answers.iter_mut()) {
                let (qx, qy, qz) = (_mm512_set1_ps(q.x), _mm512_set1_ps(q.y), _mm512_set1_ps(q.z));
                let start = (*q - anchor).length_squared();
                let mut nearest = _mm512_set1_ps(start);
                let mut nearest_leaf = _mm512_set1_epi32(-1);
                for block in 0..candidates.blocks() {
                    // This query's own test of the group's leaves: only those whose box is nearer
                    // than the anchor point are scanned.
                    let mut d = _mm512_setzero_ps();
                    for (axis, c) in [qx, qy, qz].into_iter().enumerate() {
                        // SAFETY: each block is 16 contiguous f32 inside the arrays.
                        let (blo, bhi) = unsafe {
                            (
                                _mm512_loadu_ps(candidates.boxes[axis].as_ptr().add(block * WIDTH)),
                                _mm512_loadu_ps(candidates.boxes[3 + axis].as_ptr().add(block * WIDTH)),
                            )
                        };
                        let gap = _mm512_max_ps(_mm512_max_ps(_mm512_sub_ps(blo, c), _mm512_sub_ps(c, bhi)), _mm512_setzero_ps());
                        d = _mm512_fmadd_ps(gap, gap, d);
                    }
                    let mut near = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, _mm512_set1_ps(start));
                    while near != 0 {
                        let leaf = candidates.leaves[block * WIDTH + near.trailing_zeros() as usize] as usize;
                        near &= near - 1;
                        // SAFETY: each leaf row is 16 contiguous f32.
                        let (xs, ys, zs) = unsafe {
                            (
                                _mm512_loadu_ps(self.leaf_x[leaf].as_ptr()),
                                _mm512_loadu_ps(self.leaf_y[leaf].as_ptr()),
                                _mm512_loadu_ps(self.leaf_z[leaf].as_ptr()),
                            )
                        };
                        let (dx, dy, dz) = (_mm512_sub_ps(xs, qx), _mm512_sub_ps(ys, qy), _mm512_sub_ps(zs, qz));
                        let d = _mm512_fmadd_ps(dz, dz, _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx)));
                        let nearer = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, nearest);
                        nearest = _mm512_mask_mov_ps(nearest, nearer, d);
                        nearest_leaf = _mm512_mask_mov_epi32(nearest_leaf, nearer, _mm512_set1_epi32(leaf as i32));
                    }
                }
                let best = _mm512_reduce_min_ps(nearest);
                let lane = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(nearest, _mm512_set1_ps(best)).trailing_zeros() as usize;
                let mut leaves = [0i32; WIDTH];
                // SAFETY: `leaves` is 16 i32, 64 bytes.
                unsafe { _mm512_storeu_si512(leaves.as_mut_ptr().cast(), nearest_leaf) };
                // A lane never beaten keeps the anchor point (leaf -1).
                *answer = if leaves[lane] < 0 { (best, first_slot) } else { (best, (leaves[lane] as usize * WIDTH + lane) as u32) };
            }
            hint = answers[answers.len() - 1].1;
        }
    }

    /// [`Self::nearest`] in AVX-512 registers: a node's 16 box distances or a leaf's 16 point
    /// distances are one register, the nearest unvisited child a register minimum, and a leaf
    /// is reduced only when one of its points beats the best so far.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,fma")]
    unsafe fn nearest_avx512(&self, q: Vector, hint: u32) -> (f32, u32) {
        use std::arch::x86_64::*;
        let (qx, qy, qz) = (_mm512_set1_ps(q.x), _mm512_set1_ps(q.y), _mm512_set1_ps(q.z));
        let zero = _mm512_setzero_ps();
        let box_distances = |node: &WideNode| {
            let mut d = zero;
            for (axis, c) in [qx, qy, qz].into_iter().enumerate() {
                // SAFETY: each row is 16 contiguous f32.
                let (lo, hi) = unsafe {
                    (_mm512_loadu_ps(node.lo[axis].as_ptr()), _mm512_loadu_ps(node.hi[axis].as_ptr()))
                };
                let gap = _mm512_max_ps(_mm512_max_ps(_mm512_sub_ps(lo, c), _mm512_sub_ps(c, hi)), zero);
                d = _mm512_fmadd_ps(gap, gap, d);
            }
            d
        };
        let mut best = (self.points[hint as usize] - q).length_squared();
        let mut best_slot = hint;
        let top = self.levels.len() - 1;
        let mut distances = [zero; MAX_LEVELS];
        let mut nodes = [0usize; MAX_LEVELS];
        distances[top] = box_distances(&self.levels[top][0]);
        let lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let mut level = top;
        loop {
            let d = distances[level];
            let candidates = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, _mm512_set1_ps(best));
            if candidates != 0 && level == 0 {
                // The leaves under this node that may hold a nearer point, all of them against
                // one running minimum per lane (independent work: no reduction per leaf).
                let (mut nearest, mut nearest_slot) = (_mm512_set1_ps(best), _mm512_set1_epi32(best_slot as i32));
                let mut remaining = candidates;
                while remaining != 0 {
                    let leaf = nodes[0] * WIDTH + remaining.trailing_zeros() as usize;
                    remaining &= remaining - 1;
                    // SAFETY: each leaf row is 16 contiguous f32.
                    let (xs, ys, zs) = unsafe {
                        (
                            _mm512_loadu_ps(self.leaf_x[leaf].as_ptr()),
                            _mm512_loadu_ps(self.leaf_y[leaf].as_ptr()),
                            _mm512_loadu_ps(self.leaf_z[leaf].as_ptr()),
                        )
                    };
                    let (dx, dy, dz) = (_mm512_sub_ps(xs, qx), _mm512_sub_ps(ys, qy), _mm512_sub_ps(zs, qz));
                    let d = _mm512_fmadd_ps(dz, dz, _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx)));
                    let nearer = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, nearest);
                    nearest = _mm512_mask_mov_ps(nearest, nearer, d);
                    let slots = _mm512_add_epi32(_mm512_set1_epi32((leaf * WIDTH) as i32), lanes);
                    nearest_slot = _mm512_mask_mov_epi32(nearest_slot, nearer, slots);
                }
                best = _mm512_reduce_min_ps(nearest);
                let lane = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(nearest, _mm512_set1_ps(best)).trailing_zeros();
                let mut slots = [0u32; WIDTH];
                // SAFETY: `slots` is 16 u32, 64 bytes.
                unsafe { _mm512_storeu_si512(slots.as_mut_ptr().cast(), nearest_slot) };
                best_slot = slots[lane as usize];
            }
            if candidates == 0 || level == 0 {
                if level == top {
                    return (best, best_slot);
                }
                level += 1;
                continue;
            }
            // Above the leaves: the nearest unvisited child first.
            let nearest = _mm512_reduce_min_ps(d);
            let lane = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(d, _mm512_set1_ps(nearest)).trailing_zeros();
            distances[level] = _mm512_mask_mov_ps(d, 1 << lane, _mm512_set1_ps(f32::INFINITY));
            level -= 1;
            nodes[level] = nodes[level + 1] * WIDTH + lane as usize;
            distances[level] = box_distances(&self.levels[level][nodes[level]]);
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
        if queries.is_empty() {
            return Ok(());
        }
        // Answer the queries along their own Morton curve, so that each starts from the answer
        // of a near neighbour; write the answers back in the caller's order afterwards.
        let (order, sorted) = morton_sorted(queries);
        self.write_answers(&self.answer(&sorted), &order, distances, indices);
        Ok(())
    }

    /// For each point of `other`'s reference set, its nearest point of this tree's: the second
    /// half of a chamfer pair, with no sorting (the tree's points are already in Morton order).
    fn query_tree<T: Scalar>(&self, other: &PointTree, distances: &mut [T], indices: &mut [i64]) {
        self.write_answers(&self.answer(&other.points), &other.original, distances, indices);
    }
}

/// Nearest neighbours both ways between two point sets (the two halves of a chamfer distance):
/// `a_distances[i]`/`a_indices[i]` the distance from `a[i]` to its nearest point of `b` and that
/// point's row, `b_distances`/`b_indices` the same from `b` to `a`. Each set is sorted and
/// built into a tree once, and serves as the other's queries in that order.
pub fn chamfer<T: Scalar>(
    a: &[[T; 3]],
    b: &[[T; 3]],
    a_distances: &mut [T],
    a_indices: &mut [i64],
    b_distances: &mut [T],
    b_indices: &mut [i64],
) -> GeometryResult<()> {
    let (tree_a, tree_b) = (PointTree::build(a)?, PointTree::build(b)?);
    // Both halves on this thread: handing one to a rayon thread measured no faster here (its
    // wake-up costs about what the ~0.2 ms half saves), and a `join` from outside the pool,
    // which hands both over and waits, was slower.
    tree_b.query_tree(&tree_a, a_distances, a_indices);
    tree_a.query_tree(&tree_b, b_distances, b_indices);
    Ok(())
}

/// The points in Morton order, and the row each came from.
fn morton_sorted<T: Scalar>(points: &[[T; 3]]) -> (Vec<u32>, Vec<Vector>) {
    let order = radix_order(&morton_codes(points));
    let sorted = order.iter().map(|&i| to_vector(&points[i as usize])).collect();
    (order, sorted)
}

/// 30-bit Morton codes of points over their own bounding box.
pub fn morton_codes<T: Scalar>(points: &[[T; 3]]) -> Vec<u32> {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in points {
        for axis in 0..3 {
            let c = p[axis].to_f32();
            lo[axis] = min(lo[axis], c);
            hi[axis] = max(hi[axis], c);
        }
    }
    let cells = ((1u32 << MORTON_BITS) - 1) as f32;
    let scale: [f32; 3] = std::array::from_fn(|axis| cells / max(hi[axis] - lo[axis], f32::MIN_POSITIVE));
    // (c - lo) * scale lies in [0, cells] up to rounding; the clamp keeps the table index in
    // range, and makes the unchecked conversion sound.
    let cell = |p: &[T; 3], axis: usize| {
        let c = max(min((p[axis].to_f32() - lo[axis]) * scale[axis], cells), 0.0);
        // SAFETY: c is finite and within [0, 1023].
        unsafe { c.to_int_unchecked::<u32>() as usize }
    };
    points
        .iter()
        .map(|p| SPREAD[cell(p, 0)] | (SPREAD[cell(p, 1)] << 1) | (SPREAD[cell(p, 2)] << 2))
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
        let duplicates = reference[..50].to_vec();
        reference.extend_from_slice(&duplicates);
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
    fn every_tree_depth_matches_brute_force() {
        // Sizes around the leaf and node widths, up to a four-level tree (16^4 points).
        let mut state = 11u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for size in [1usize, 2, 15, 16, 17, 255, 256, 257, 4095, 4097, 70_000] {
            // Points on a sphere's surface (as sampled object points are), queries around it.
            let reference: Vec<[f32; 3]> = (0..size)
                .map(|_| {
                    let v = Vector::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5);
                    let v = v / v.length().max(1e-6) * 0.05;
                    [v.x, v.y, v.z]
                })
                .collect();
            let queries: Vec<[f32; 3]> = (0..300)
                .map(|_| [0.3 * uniform() - 0.15, 0.3 * uniform() - 0.15, 0.3 * uniform() - 0.15])
                .collect();
            let tree = PointTree::build(&reference).unwrap();
            let mut d = vec![0.0f32; queries.len()];
            let mut idx = vec![0i64; queries.len()];
            tree.query(&queries, &mut d, &mut idx).unwrap();
            for (k, q) in queries.iter().enumerate() {
                let dist = |r: &[f32; 3]| (to_vector(r) - to_vector(q)).length_squared();
                let best = reference.iter().map(dist).fold(f32::MAX, f32::min);
                let got = dist(&reference[idx[k] as usize]);
                assert!(got <= best, "size {size}, query {k}: {got} vs {best}");
                assert!((d[k] * d[k] - best).abs() <= 1e-6 * best.max(1e-12), "size {size}, query {k}");
            }
        }
    }

    #[test]
    fn chamfer_equals_two_queries() {
        let mut state = 5u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f64 / (1u64 << 24) as f64
        };
        for (na, nb) in [(1usize, 1usize), (3, 700), (775, 4096), (5000, 40)] {
            let a: Vec<[f64; 3]> = (0..na).map(|_| [uniform(), uniform(), 0.1 * uniform()]).collect();
            let b: Vec<[f64; 3]> = (0..nb).map(|_| [uniform() + 0.3, uniform(), uniform()]).collect();
            let (mut da, mut ia, mut db, mut ib) = (vec![0.0; na], vec![0i64; na], vec![0.0; nb], vec![0i64; nb]);
            chamfer(&a, &b, &mut da, &mut ia, &mut db, &mut ib).unwrap();
            let (mut qa, mut ja, mut qb, mut jb) = (vec![0.0; na], vec![0i64; na], vec![0.0; nb], vec![0i64; nb]);
            PointTree::build(&b).unwrap().query(&a, &mut qa, &mut ja).unwrap();
            PointTree::build(&a).unwrap().query(&b, &mut qb, &mut jb).unwrap();
            assert_eq!((da, db), (qa, qb), "sizes {na}, {nb}");
            // Indices may differ only between equally near points (none here: random points).
            assert_eq!((ia, ib), (ja, jb), "sizes {na}, {nb}");
        }
    }

    #[test]
    fn portable_kernels_match_brute_force() {
        // The group scan and the per-query descent used on CPUs without AVX-512 (on this one
        // only through these direct calls).
        let mut state = 3u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for size in [1usize, 17, 300, 5000] {
            let reference: Vec<[f32; 3]> = (0..size).map(|_| [uniform(), uniform(), 0.2 * uniform()]).collect();
            let tree = PointTree::build(&reference).unwrap();
            // Clustered queries (groups that pass) and scattered ones (groups that overflow).
            let mut queries: Vec<[f32; 3]> = (0..200).map(|_| [uniform() * 1.4 - 0.2, uniform(), uniform() - 0.5]).collect();
            queries.extend((0..400).map(|_| [0.5 + 0.02 * uniform(), 0.5 + 0.02 * uniform(), 0.3]));
            let (_, sorted) = morton_sorted(&queries);
            let mut grouped = vec![(0.0, 0); sorted.len()];
            tree.answer_groups(&sorted, &mut grouped);
            for (k, q) in sorted.iter().enumerate() {
                let best = reference.iter().map(|r| (to_vector(r) - *q).length_squared()).fold(f32::MAX, f32::min);
                let descended = tree.nearest(*q, 0);
                for (d2, slot) in [grouped[k], descended] {
                    assert_eq!(d2, best, "size {size}");
                    assert_eq!((tree.points[slot as usize] - *q).length_squared(), best);
                }
            }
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
