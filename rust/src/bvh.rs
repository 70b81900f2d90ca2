//! A flat bounding-volume hierarchy over a mesh's triangles, built for nearest-point queries.
//!
//! parry's own BVH is generic over shapes and visitors; nearest-point queries on one static
//! triangle mesh go faster with a layout made for them: nodes are 32 bytes (two per cache line),
//! the two children of a node sit side by side, triangles are stored in leaf order, and the
//! traversal is depth-first, nearer child first, with a caller-supplied warm start (the triangle
//! that answered a nearby query) so most of the tree is pruned from the first step.
//! The point-triangle projection itself is parry's.

use parry3d::math::Vector;
use parry3d::query::PointQuery;
use parry3d::shape::{FeatureId, Triangle};

/// Leaves hold at most this many triangles: small enough that a leaf costs a few projections,
/// large enough that the tree stays shallow.
const MAX_LEAF_TRIANGLES: usize = 4;
const SAH_BINS: usize = 12;
/// Depth beyond which the build stops trusting SAH and splits at the median, so the
/// traversal stack below can never overflow.
const MEDIAN_SPLIT_DEPTH: usize = 40;
const TRAVERSAL_STACK: usize = 64;

#[derive(Clone, Copy, Debug)]
#[repr(C)]
struct Node {
    min: Vector,
    /// Interior: index of the left child (the right one follows it). Leaf: first triangle.
    first: u32,
    max: Vector,
    /// 0 for an interior node, else the number of triangles of the leaf.
    count: u32,
}

/// The answer to one nearest-point query.
#[derive(Clone, Copy, Debug)]
pub struct Nearest {
    pub point: Vector,
    pub distance_squared: f32,
    /// Index of the triangle in leaf order (use [`TriangleBvh::face_of`] for the mesh's index).
    pub slot: u32,
    pub feature: FeatureId,
}

pub struct TriangleBvh {
    nodes: Vec<Node>,
    /// Leaf-order triangles in the form the distance-only test wants.
    prepared: Vec<PreparedTriangle>,
    triangles: Vec<Triangle>,
    faces: Vec<u32>,
}

/// A triangle as corner `a`, edges `ab`, `ac` and unit normal: the squared distance to it then
/// costs a handful of dot products, and inside the face region just one.
#[derive(Clone, Copy, Debug)]
struct PreparedTriangle {
    a: Vector,
    ab: Vector,
    ac: Vector,
    normal: Vector,
}

impl PreparedTriangle {
    fn new(t: &Triangle) -> Self {
        let (ab, ac) = (t.b - t.a, t.c - t.a);
        PreparedTriangle {
            a: t.a,
            ab,
            ac,
            normal: ab.cross(ac).normalize_or_zero(),
        }
    }

    /// Squared distance from `p` (Ericson, Real-Time Collision Detection, 5.1.5, by Voronoi
    /// regions). NaN for a zero-area triangle, which the caller then projects with parry.
    #[inline(always)]
    fn distance_squared(&self, p: Vector) -> f32 {
        let (ab, ac) = (self.ab, self.ac);
        let ap = p - self.a;
        let d1 = ab.dot(ap);
        let d2 = ac.dot(ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return ap.length_squared();
        }
        let bp = ap - ab;
        let d3 = ab.dot(bp);
        let d4 = ac.dot(bp);
        if d3 >= 0.0 && d4 <= d3 {
            return bp.length_squared();
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            return (ap - ab * v).length_squared();
        }
        let cp = ap - ac;
        let d5 = ab.dot(cp);
        let d6 = ac.dot(cp);
        if d6 >= 0.0 && d5 <= d6 {
            return cp.length_squared();
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            return (ap - ac * w).length_squared();
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            return (bp - (ac - ab) * w).length_squared();
        }
        if self.normal == Vector::ZERO {
            return f32::NAN;
        }
        // Inside the face region the distance is the height over the plane.
        let h = self.normal.dot(ap);
        h * h
    }
}

#[inline(always)]
fn box_distance_squared(min: Vector, max: Vector, p: Vector) -> f32 {
    let below = min - p;
    let above = p - max;
    let gap = below.max(above).max(Vector::ZERO);
    gap.length_squared()
}

impl TriangleBvh {
    /// Builds the hierarchy over `faces` (indices into `vertices`, already validated).
    pub fn build(vertices: &[Vector], faces: &[[u32; 3]]) -> Self {
        let corners = |f: &[u32; 3]| {
            [
                vertices[f[0] as usize],
                vertices[f[1] as usize],
                vertices[f[2] as usize],
            ]
        };
        let bounds: Vec<(Vector, Vector)> = faces
            .iter()
            .map(|f| {
                let [a, b, c] = corners(f);
                (a.min(b).min(c), a.max(b).max(c))
            })
            .collect();
        let centroids: Vec<Vector> = bounds.iter().map(|(lo, hi)| (*lo + *hi) * 0.5).collect();
        let mut order: Vec<u32> = (0..faces.len() as u32).collect();
        let mut nodes: Vec<Node> = Vec::with_capacity(2 * faces.len().max(1));
        nodes.push(Node {
            min: Vector::ZERO,
            first: 0,
            max: Vector::ZERO,
            count: 0,
        });

        // Explicit work list instead of recursion: (node, start, end, depth).
        let mut work = vec![(0usize, 0usize, faces.len(), 0usize)];
        while let Some((node, start, end, depth)) = work.pop() {
            let range = &mut order[start..end];
            let (mut lo, mut hi) = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
            let (mut clo, mut chi) = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
            for &t in range.iter() {
                let (blo, bhi) = bounds[t as usize];
                lo = lo.min(blo);
                hi = hi.max(bhi);
                clo = clo.min(centroids[t as usize]);
                chi = chi.max(centroids[t as usize]);
            }
            nodes[node].min = lo;
            nodes[node].max = hi;
            let count = end - start;
            if count <= MAX_LEAF_TRIANGLES {
                nodes[node].first = start as u32;
                nodes[node].count = count as u32;
                continue;
            }
            let extent = chi - clo;
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = if extent[axis] <= 0.0 {
                // All centroids coincide: any split is as good as another.
                start + count / 2
            } else if depth >= MEDIAN_SPLIT_DEPTH {
                range.select_nth_unstable_by(count / 2, |a, b| {
                    centroids[*a as usize][axis].total_cmp(&centroids[*b as usize][axis])
                });
                start + count / 2
            } else {
                match sah_split(range, &bounds, &centroids, axis, clo[axis], extent[axis]) {
                    Some(left_count) => start + left_count,
                    None => {
                        range.select_nth_unstable_by(count / 2, |a, b| {
                            centroids[*a as usize][axis].total_cmp(&centroids[*b as usize][axis])
                        });
                        start + count / 2
                    }
                }
            };
            let left = nodes.len();
            nodes.push(nodes[node]);
            nodes.push(nodes[node]);
            nodes[node].first = left as u32;
            nodes[node].count = 0;
            work.push((left + 1, mid, end, depth + 1));
            work.push((left, start, mid, depth + 1));
        }

        let triangles: Vec<Triangle> = order
            .iter()
            .map(|&t| {
                let [a, b, c] = corners(&faces[t as usize]);
                Triangle::new(a, b, c)
            })
            .collect();
        let prepared = triangles.iter().map(PreparedTriangle::new).collect();
        TriangleBvh {
            nodes,
            prepared,
            triangles,
            faces: order,
        }
    }

    /// The mesh's face index of the triangle stored at leaf-order `slot`.
    #[inline(always)]
    pub fn face_of(&self, slot: u32) -> u32 {
        self.faces[slot as usize]
    }

    #[inline(always)]
    fn project(&self, slot: u32, p: Vector) -> Nearest {
        let (projection, feature) =
            self.triangles[slot as usize].project_local_point_and_get_feature(p);
        Nearest {
            point: projection.point,
            distance_squared: (projection.point - p).length_squared(),
            slot,
            feature,
        }
    }

    /// Squared distance to the triangle at `slot`, by the cheap test, falling back to parry's
    /// projection for zero-area triangles.
    #[inline(always)]
    fn distance_squared(&self, slot: u32, p: Vector) -> f32 {
        let d = self.prepared[slot as usize].distance_squared(p);
        if d.is_nan() {
            self.project(slot, p).distance_squared
        } else {
            d
        }
    }

    /// The nearest point of the mesh to `p`. `hint` is a leaf-order slot to start from (the
    /// answer of a nearby query makes a tight first bound); any slot is correct, only speed varies.
    pub fn nearest(&self, p: Vector, hint: u32) -> Nearest {
        let hint = if (hint as usize) < self.triangles.len() {
            hint
        } else {
            0
        };
        // Candidates are ranked by the distance-only test; only the winner is projected with
        // parry, which also names the feature (face, edge, vertex) the sign needs.
        let mut best_slot = hint;
        let mut best = self.distance_squared(hint, p);
        let mut stack = [(0u32, 0f32); TRAVERSAL_STACK];
        let mut depth = 0usize;
        let mut node = &self.nodes[0];
        loop {
            if node.count > 0 {
                for slot in node.first..node.first + node.count {
                    let d = self.distance_squared(slot, p);
                    if d < best {
                        best = d;
                        best_slot = slot;
                    }
                }
            } else {
                let left = node.first as usize;
                let (a, b) = (&self.nodes[left], &self.nodes[left + 1]);
                let da = box_distance_squared(a.min, a.max, p);
                let db = box_distance_squared(b.min, b.max, p);
                let (near, far, d_near, d_far) = if da <= db {
                    (left, left + 1, da, db)
                } else {
                    (left + 1, left, db, da)
                };
                if d_far < best {
                    stack[depth] = (far as u32, d_far);
                    depth += 1;
                }
                if d_near < best {
                    node = &self.nodes[near];
                    continue;
                }
            }
            // Pop the next subtree that can still hold something nearer.
            loop {
                if depth == 0 {
                    return self.project(best_slot, p);
                }
                depth -= 1;
                let (index, d) = stack[depth];
                if d < best {
                    node = &self.nodes[index as usize];
                    break;
                }
            }
        }
    }
}

/// Binned surface-area-heuristic split of `range` along `axis`; partitions `range` in place and
/// returns the size of the left part, or `None` when no binned split beats keeping it whole.
fn sah_split(
    range: &mut [u32],
    bounds: &[(Vector, Vector)],
    centroids: &[Vector],
    axis: usize,
    origin: f32,
    extent: f32,
) -> Option<usize> {
    #[derive(Clone, Copy)]
    struct Bin {
        lo: Vector,
        hi: Vector,
        count: usize,
    }
    let empty = Bin {
        lo: Vector::splat(f32::MAX),
        hi: Vector::splat(f32::MIN),
        count: 0,
    };
    let area = |lo: Vector, hi: Vector| {
        let d = (hi - lo).max(Vector::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    };
    let scale = SAH_BINS as f32 / extent;
    let bin_of =
        |t: u32| (((centroids[t as usize][axis] - origin) * scale) as usize).min(SAH_BINS - 1);
    let mut bins = [empty; SAH_BINS];
    for &t in range.iter() {
        let bin = &mut bins[bin_of(t)];
        let (lo, hi) = bounds[t as usize];
        bin.lo = bin.lo.min(lo);
        bin.hi = bin.hi.max(hi);
        bin.count += 1;
    }
    // Sweep from the right to get the cost of every right part, then from the left.
    let mut right_cost = [0f32; SAH_BINS];
    let mut acc = empty;
    for i in (1..SAH_BINS).rev() {
        acc.lo = acc.lo.min(bins[i].lo);
        acc.hi = acc.hi.max(bins[i].hi);
        acc.count += bins[i].count;
        right_cost[i] = if acc.count > 0 {
            area(acc.lo, acc.hi) * acc.count as f32
        } else {
            0.0
        };
    }
    let mut acc = empty;
    let mut best: Option<(f32, usize)> = None;
    for i in 0..SAH_BINS - 1 {
        acc.lo = acc.lo.min(bins[i].lo);
        acc.hi = acc.hi.max(bins[i].hi);
        acc.count += bins[i].count;
        if acc.count == 0 || acc.count == range.len() {
            continue;
        }
        let cost = area(acc.lo, acc.hi) * acc.count as f32 + right_cost[i + 1];
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, i));
        }
    }
    let (_, split_bin) = best?;
    // Partition in place: triangles whose bin is <= split_bin go left.
    let mut left = 0;
    for i in 0..range.len() {
        if bin_of(range[i]) <= split_bin {
            range.swap(i, left);
            left += 1;
        }
    }
    Some(left)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(vertices: &[Vector], faces: &[[u32; 3]], p: Vector) -> f32 {
        faces
            .iter()
            .map(|f| {
                let t = Triangle::new(
                    vertices[f[0] as usize],
                    vertices[f[1] as usize],
                    vertices[f[2] as usize],
                );
                (t.project_local_point(p, true).point - p).length_squared()
            })
            .fold(f32::MAX, f32::min)
    }

    /// A wavy grid surface: many triangles, uneven sizes.
    fn wavy_grid(n: usize) -> (Vec<Vector>, Vec<[u32; 3]>) {
        let mut vertices = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                let (x, y) = (i as f32 / n as f32, j as f32 / n as f32);
                vertices.push(Vector::new(x, y, 0.1 * (6.0 * x).sin() * (4.0 * y).cos()));
            }
        }
        let mut faces = Vec::new();
        let at = |i: usize, j: usize| (i * (n + 1) + j) as u32;
        for i in 0..n {
            for j in 0..n {
                faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        (vertices, faces)
    }

    #[test]
    fn nearest_matches_brute_force_from_any_hint() {
        let (vertices, faces) = wavy_grid(30);
        let bvh = TriangleBvh::build(&vertices, &faces);
        let mut state = 12345u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for k in 0..500 {
            let p = Vector::new(
                uniform() * 1.6 - 0.3,
                uniform() * 1.6 - 0.3,
                uniform() - 0.5,
            );
            let expected = brute_force(&vertices, &faces, p);
            let got = bvh.nearest(p, (k * 37) as u32 % faces.len() as u32);
            assert!(
                (got.distance_squared - expected).abs() <= 1e-6 * expected.max(1e-6),
                "query {p:?}: {} vs brute force {}",
                got.distance_squared,
                expected
            );
            let face = bvh.face_of(got.slot) as usize;
            let own = brute_force(&vertices, &faces[face..face + 1], p);
            assert!((own - got.distance_squared).abs() <= 1e-6 * own.max(1e-6));
        }
    }

    #[test]
    fn degenerate_centroids_still_build_a_shallow_tree() {
        // Many copies of one triangle: every centroid coincides.
        let vertices = vec![Vector::ZERO, Vector::X, Vector::Y];
        let faces = vec![[0, 1, 2]; 1000];
        let bvh = TriangleBvh::build(&vertices, &faces);
        let got = bvh.nearest(Vector::new(0.2, 0.2, 1.0), 0);
        assert!((got.distance_squared - 1.0).abs() < 1e-6);
    }
}
