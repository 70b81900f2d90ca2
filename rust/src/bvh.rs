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
    /// The same triangles in the form the branch-free packet test wants.
    packet_prepared: Vec<PacketTriangle>,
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

/// Queries answered together by [`TriangleBvh::nearest_packet`], one per vector lane: one
/// AVX-512 register of f32 (8 and 32 were slower on the mug benchmark).
pub const PACKET: usize = 16;

/// A triangle as corner `a`, edges `ab`, `ac`, `bc`, unit normal and the reciprocals the
/// branch-free test needs: the distance is the height over the plane where the point projects
/// inside, else the distance to the nearest of the three edges (segments).
#[derive(Clone, Copy, Debug)]
struct PacketTriangle {
    a: Vector,
    ab: Vector,
    ac: Vector,
    normal: Vector,
    ab_ab: f32,
    ab_ac: f32,
    ac_ac: f32,
    /// 1 / (|ab|^2 |ac|^2 - (ab.ac)^2): infinite or NaN for a zero-area triangle, which makes
    /// the inside test false, leaving the segment distances, right for a degenerate one too.
    inverse_area: f32,
    inverse_ab: f32,
    inverse_ac: f32,
    inverse_bc: f32,
}

impl PacketTriangle {
    fn new(t: &Triangle) -> Self {
        let (ab, ac) = (t.b - t.a, t.c - t.a);
        let bc = ac - ab;
        let (ab_ab, ab_ac, ac_ac) = (ab.dot(ab), ab.dot(ac), ac.dot(ac));
        PacketTriangle {
            a: t.a,
            ab,
            ac,
            normal: ab.cross(ac).normalize_or_zero(),
            ab_ab,
            ab_ac,
            ac_ac,
            inverse_area: 1.0 / (ab_ab * ac_ac - ab_ac * ab_ac),
            inverse_ab: 1.0 / ab_ab,
            inverse_ac: 1.0 / ac_ac,
            inverse_bc: 1.0 / bc.dot(bc),
        }
    }

    /// Squared distances from the packet's points to the triangle, without branches.
    #[inline(always)]
    fn distances_squared(
        &self,
        px: &[f32; PACKET],
        py: &[f32; PACKET],
        pz: &[f32; PACKET],
    ) -> [f32; PACKET] {
        let mut out = [0f32; PACKET];
        let (ab, ac, n) = (self.ab, self.ac, self.normal);
        let bc = ac - ab;
        for k in 0..PACKET {
            let (x, y, z) = (px[k] - self.a.x, py[k] - self.a.y, pz[k] - self.a.z);
            let ap_ab = x * ab.x + y * ab.y + z * ab.z;
            let ap_ac = x * ac.x + y * ac.y + z * ac.z;
            let v = (self.ac_ac * ap_ab - self.ab_ac * ap_ac) * self.inverse_area;
            let w = (self.ab_ab * ap_ac - self.ab_ac * ap_ab) * self.inverse_area;
            let inside = v >= 0.0 && w >= 0.0 && v + w <= 1.0;
            let height = x * n.x + y * n.y + z * n.z;
            // Not `f32::clamp`: that keeps a NaN (0/0 on a zero-length edge), max/min drop it.
            #[allow(clippy::manual_clamp)]
            let clamp = |t: f32| t.max(0.0).min(1.0);
            let t = clamp(ap_ab * self.inverse_ab);
            let (ex, ey, ez) = (x - ab.x * t, y - ab.y * t, z - ab.z * t);
            let on_ab = ex * ex + ey * ey + ez * ez;
            let t = clamp(ap_ac * self.inverse_ac);
            let (ex, ey, ez) = (x - ac.x * t, y - ac.y * t, z - ac.z * t);
            let on_ac = ex * ex + ey * ey + ez * ez;
            let (bx, by, bz) = (x - ab.x, y - ab.y, z - ab.z);
            let t = clamp((bx * bc.x + by * bc.y + bz * bc.z) * self.inverse_bc);
            let (ex, ey, ez) = (bx - bc.x * t, by - bc.y * t, bz - bc.z * t);
            let on_bc = ex * ex + ey * ey + ez * ez;
            let on_edges = on_ab.min(on_ac).min(on_bc);
            out[k] = if inside { height * height } else { on_edges };
        }
        out
    }
}

#[inline(always)]
fn box_distances_squared(
    min: Vector,
    max: Vector,
    px: &[f32; PACKET],
    py: &[f32; PACKET],
    pz: &[f32; PACKET],
) -> [f32; PACKET] {
    let mut d = [0f32; PACKET];
    for k in 0..PACKET {
        let gx = (min.x - px[k]).max(px[k] - max.x).max(0.0);
        let gy = (min.y - py[k]).max(py[k] - max.y).max(0.0);
        let gz = (min.z - pz[k]).max(pz[k] - max.z).max(0.0);
        d[k] = gx * gx + gy * gy + gz * gz;
    }
    d
}

/// Whether some lane's box distance is below its bound, and the smallest such distance.
#[inline(always)]
fn any_below(d: &[f32; PACKET], best: &[f32; PACKET]) -> (bool, f32) {
    let mut hit = false;
    let mut nearest = f32::INFINITY;
    for k in 0..PACKET {
        hit |= d[k] < best[k];
        nearest = nearest.min(d[k]);
    }
    (hit, nearest)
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
        let packet_prepared = triangles.iter().map(PacketTriangle::new).collect();
        TriangleBvh {
            nodes,
            prepared,
            packet_prepared,
            triangles,
            faces: order,
        }
    }

    /// The mesh's face index of the triangle stored at leaf-order `slot`.
    #[inline(always)]
    pub fn face_of(&self, slot: u32) -> u32 {
        self.faces[slot as usize]
    }

    #[inline]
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

impl TriangleBvh {
    /// The nearest points of the mesh to [`PACKET`] points at once (close together, e.g.
    /// consecutive along a Morton curve): one traversal enters a node if it may hold something
    /// nearer for any of them, and each leaf triangle is tested against all of them in vector
    /// lanes, without branches. `hint` is a leaf-order slot to start every lane from.
    pub fn nearest_packet(&self, points: &[Vector; PACKET], hint: u32) -> [Nearest; PACKET] {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            unsafe fn avx512(
                bvh: &TriangleBvh,
                points: &[Vector; PACKET],
                hint: u32,
            ) -> [Nearest; PACKET] {
                bvh.nearest_packet_lanes(points, hint)
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(
                bvh: &TriangleBvh,
                points: &[Vector; PACKET],
                hint: u32,
            ) -> [Nearest; PACKET] {
                bvh.nearest_packet_lanes(points, hint)
            }
            // SAFETY: each variant runs only on a CPU that reports the features it was built for.
            unsafe {
                if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512vl") {
                    return avx512(self, points, hint);
                }
                if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                    return avx2(self, points, hint);
                }
            }
        }
        self.nearest_packet_lanes(points, hint)
    }

    /// [`Self::nearest_packet`], compiled into each of its vector-unit variants.
    #[inline(always)]
    fn nearest_packet_lanes(&self, points: &[Vector; PACKET], hint: u32) -> [Nearest; PACKET] {
        let hint = if (hint as usize) < self.triangles.len() {
            hint
        } else {
            0
        };
        let px: [f32; PACKET] = std::array::from_fn(|k| points[k].x);
        let py: [f32; PACKET] = std::array::from_fn(|k| points[k].y);
        let pz: [f32; PACKET] = std::array::from_fn(|k| points[k].z);
        let mut best = self.packet_prepared[hint as usize].distances_squared(&px, &py, &pz);
        let mut best_slot = [hint; PACKET];
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut depth = 0usize;
        let mut node = &self.nodes[0];
        loop {
            if node.count > 0 {
                for slot in node.first..node.first + node.count {
                    let d = self.packet_prepared[slot as usize].distances_squared(&px, &py, &pz);
                    for k in 0..PACKET {
                        let nearer = d[k] < best[k];
                        best[k] = if nearer { d[k] } else { best[k] };
                        best_slot[k] = if nearer { slot } else { best_slot[k] };
                    }
                }
            } else {
                let left = node.first as usize;
                let (a, b) = (&self.nodes[left], &self.nodes[left + 1]);
                let (hit_a, near_a) =
                    any_below(&box_distances_squared(a.min, a.max, &px, &py, &pz), &best);
                let (hit_b, near_b) =
                    any_below(&box_distances_squared(b.min, b.max, &px, &py, &pz), &best);
                let (near, far, hit_near, hit_far) = if near_a <= near_b {
                    (left, left + 1, hit_a, hit_b)
                } else {
                    (left + 1, left, hit_b, hit_a)
                };
                if hit_far {
                    stack[depth] = far as u32;
                    depth += 1;
                }
                if hit_near {
                    node = &self.nodes[near];
                    continue;
                }
            }
            // Pop the next subtree that can still hold something nearer for some lane.
            loop {
                if depth == 0 {
                    return std::array::from_fn(|k| self.project(best_slot[k], points[k]));
                }
                depth -= 1;
                let candidate = &self.nodes[stack[depth] as usize];
                if any_below(
                    &box_distances_squared(candidate.min, candidate.max, &px, &py, &pz),
                    &best,
                )
                .0
                {
                    node = candidate;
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
    fn packets_match_brute_force_and_single_queries() {
        let (mut vertices, mut faces) = wavy_grid(30);
        // A zero-area sliver (three collinear corners) and a point-like one.
        let base = vertices.len() as u32;
        vertices.extend([
            Vector::new(0.5, 0.5, 0.3),
            Vector::new(0.6, 0.5, 0.3),
            Vector::new(0.7, 0.5, 0.3),
        ]);
        faces.push([base, base + 1, base + 2]);
        let mut state = 777u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let bvh = TriangleBvh::build(&vertices, &faces);
        for k in 0..100 {
            // Packets of nearby points and, every other time, points spread over the grid.
            let spread = if k % 2 == 0 { 0.05 } else { 1.5 };
            let centre = Vector::new(uniform(), uniform(), uniform() * 0.8 - 0.3);
            let points: [Vector; PACKET] = std::array::from_fn(|_| {
                centre + Vector::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * spread
            });
            let answers = bvh.nearest_packet(&points, (k * 53) as u32 % faces.len() as u32);
            for (p, got) in points.iter().zip(&answers) {
                let expected = brute_force(&vertices, &faces, *p);
                assert!(
                    (got.distance_squared - expected).abs() <= 1e-6 * expected.max(1e-6),
                    "query {p:?}: {} vs brute force {}",
                    got.distance_squared,
                    expected
                );
                let face = bvh.face_of(got.slot) as usize;
                let own = brute_force(&vertices, &faces[face..face + 1], *p);
                assert!((own - got.distance_squared).abs() <= 1e-6 * own.max(1e-6));
            }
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
