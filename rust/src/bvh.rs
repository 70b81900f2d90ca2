//! A flat bounding-volume hierarchy over a mesh's triangles, built for nearest-point queries.
//!
//! parry's own BVH is generic over shapes and visitors; nearest-point queries on one static
//! triangle mesh go faster with a layout made for them: nodes are 32 bytes (two per cache line),
//! the two children of a node sit side by side, triangles are stored in leaf order, and the
//! traversal is depth-first, nearer child first, with a caller-supplied warm start (the triangle
//! that answered a nearby query) so most of the tree is pruned from the first step.
//!
//! Precision on sliver and needle triangles (scans and CAD exports are full of them): every
//! triangle is tested in its own orthonormal frame, computed once in f64 at build time, with
//! the longest edge as the x axis. The point's in-plane coordinates and height are then three
//! well-conditioned f32 dot products, each off by a few f32 ulps of the point's distance from
//! the corner; the face-region test runs on those coordinates and is cut to the longest edge's
//! extent, so a point can be misfiled as "over the face" only within that rounding of the
//! triangle, never millimetres beyond its tip. (The barycentric test this replaces divided by
//! the f32 Gram determinant `|ab|²|ac|² - (ab·ac)²`, which cancels to noise for nearly
//! collinear corners and let far faces win.) The winner is projected once more in f64.

use parry3d::math::Vector;

use crate::coords::DVec3;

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

/// The part of a triangle a nearest point lies on, in the face's own corner order: corner
/// `k` is `face[k]`, edge `e` joins corners `e` and `(e + 1) % 3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Feature {
    Face,
    Edge(u8),
    Vertex(u8),
}

/// The answer to one nearest-point query, in f64.
#[derive(Clone, Copy, Debug)]
pub struct Nearest {
    pub point: DVec3,
    pub distance_squared: f64,
    /// Index of the triangle in leaf order (use [`TriangleBvh::face_of`] for the mesh's index).
    pub slot: u32,
    pub feature: Feature,
}

pub struct TriangleBvh {
    nodes: Vec<Node>,
    /// Leaf-order triangles in the form the f32 distance kernels want.
    framed: Vec<FramedTriangle>,
    /// The same triangles' corners in the face's own order, for the final f64 projection.
    corners: Vec<[Vector; 3]>,
    faces: Vec<u32>,
}

/// A triangle's orthonormal frame, in f64: origin `a` (the start of the longest edge, corner
/// `start` of the face), `e1` along that edge (to `b`, at distance `length`), `n` the unit
/// normal (right-hand rule, so the face's orientation is kept), `e2 = n × e1`; the third
/// corner `c` is at `(cx, cy)` in the plane, `cy >= 0` up to rounding. For a flat triangle
/// (zero area, `flat`) `n` is any unit vector perpendicular to `e1`.
struct Frame {
    start: usize,
    a: DVec3,
    e1: DVec3,
    e2: DVec3,
    n: DVec3,
    length: f64,
    cx: f64,
    cy: f64,
    flat: bool,
}

fn any_perpendicular(v: DVec3) -> DVec3 {
    let other = if v.x.abs() <= v.y.abs() && v.x.abs() <= v.z.abs() {
        DVec3::new(1.0, 0.0, 0.0)
    } else if v.y.abs() <= v.z.abs() {
        DVec3::new(0.0, 1.0, 0.0)
    } else {
        DVec3::new(0.0, 0.0, 1.0)
    };
    v.cross(other).normalize_or_zero()
}

impl Frame {
    fn new(corners: [DVec3; 3]) -> Self {
        let edge = |e: usize| corners[(e + 1) % 3] - corners[e];
        let lengths = [0, 1, 2].map(|e| edge(e).length_squared());
        let start = if lengths[0] >= lengths[1] && lengths[0] >= lengths[2] {
            0
        } else if lengths[1] >= lengths[2] {
            1
        } else {
            2
        };
        let a = corners[start];
        // Differences of f32 corners are exact in f64, and so are the products in the cross
        // product: the normal of a sliver is right to f64 rounding.
        let ab = corners[(start + 1) % 3] - a;
        let ac = corners[(start + 2) % 3] - a;
        let length = lengths[start].sqrt();
        let e1 = if length > 0.0 {
            ab * (1.0 / length)
        } else {
            DVec3::new(1.0, 0.0, 0.0)
        };
        let normal = ab.cross(ac).normalize_or_zero();
        let flat = normal == DVec3::ZERO;
        let n = if flat { any_perpendicular(e1) } else { normal };
        let e2 = n.cross(e1);
        Frame {
            start,
            a,
            e1,
            e2,
            n,
            length,
            cx: ac.dot(e1),
            cy: if flat { 0.0 } else { ac.dot(e2) },
            flat,
        }
    }
}

/// `1 / value`, kept finite (and 0 for 0) so that the clamped edge parameters never see NaN.
fn bounded_inverse(value: f64) -> f32 {
    if value > 0.0 {
        (1.0 / value).min(f32::MAX as f64) as f32
    } else {
        0.0
    }
}

/// A flat (zero-area) triangle's squared distance is ranked this much larger: it is a segment
/// that, in a closed mesh, lies on an edge of a proper face, and it has no normal, so where the
/// two tie the proper face must win for the sign (a point beside a box edge whose faces have
/// exactly flat slivers along it got sign 0). 1 + 2^-18 is ~16 times the kernel's f32 rounding
/// on such ties; the reported distance is the winner's exact f64 one, so at worst it is 2e-6
/// (relative) longer than a flat triangle's nearer point.
const FLAT_PENALTY: f32 = 1.0 + 1.0 / 262144.0;

/// Queries answered together by [`TriangleBvh::nearest_packet`], one per vector lane: one
/// AVX-512 register of f32 (8 and 32 were slower on the mug benchmark).
pub const PACKET: usize = 16;

/// A triangle as the f32 kernels test it: its [`Frame`] rounded to f32, with the reciprocals
/// of the two other edges' squared lengths. The squared distance is the height over the plane
/// squared plus the squared in-plane distance to the triangle, which is 0 over the face and
/// otherwise the distance to the nearest of the three edges (segments).
#[derive(Clone, Copy, Debug)]
struct FramedTriangle {
    a: Vector,
    e1: Vector,
    e2: Vector,
    n: Vector,
    length: f32,
    /// `length`, or -1 for a flat triangle, which has no face region.
    face_length: f32,
    /// 1, or [`FLAT_PENALTY`] for a flat triangle (see there).
    penalty: f32,
    cx: f32,
    cy: f32,
    /// `cx - length`: the x of `c - b`.
    wx: f32,
    inverse_ac: f32,
    inverse_bc: f32,
}

impl FramedTriangle {
    fn new(corners: &[Vector; 3]) -> Self {
        let f = Frame::new(corners.map(DVec3::from_f32));
        let wx = f.cx - f.length;
        FramedTriangle {
            a: f.a.to_f32(),
            e1: f.e1.to_f32(),
            e2: f.e2.to_f32(),
            n: f.n.to_f32(),
            length: f.length as f32,
            face_length: if f.flat { -1.0 } else { f.length as f32 },
            penalty: if f.flat { FLAT_PENALTY } else { 1.0 },
            cx: f.cx as f32,
            cy: f.cy as f32,
            wx: wx as f32,
            inverse_ac: bounded_inverse(f.cx * f.cx + f.cy * f.cy),
            inverse_bc: bounded_inverse(wx * wx + f.cy * f.cy),
        }
    }

    /// Squared distance from `a + (x, y, z)` to the triangle, without branches (LLVM turns a
    /// loop of these over lanes into vector code).
    #[inline(always)]
    fn distance_squared(&self, x: f32, y: f32, z: f32) -> f32 {
        let (e1, e2, n) = (self.e1, self.e2, self.n);
        let u = x * e1.x + y * e1.y + z * e1.z;
        let v = x * e2.x + y * e2.y + z * e2.z;
        let h = x * n.x + y * n.y + z * n.z;
        // Not `f32::clamp`: max/min keep the bounds even for a NaN argument.
        #[allow(clippy::manual_clamp)]
        let unit = |t: f32| t.max(0.0).min(1.0);
        // Edge a-b: the x axis from 0 to length.
        #[allow(clippy::manual_clamp)]
        let du = u - u.max(0.0).min(self.length);
        let on_ab = du * du + v * v;
        // Edge a-c.
        let t = unit((u * self.cx + v * self.cy) * self.inverse_ac);
        let (eu, ev) = (u - self.cx * t, v - self.cy * t);
        let on_ac = eu * eu + ev * ev;
        // Edge b-c.
        let qu = u - self.length;
        let t = unit((qu * self.wx + v * self.cy) * self.inverse_bc);
        let (eu, ev) = (qu - self.wx * t, v - self.cy * t);
        let on_bc = eu * eu + ev * ev;
        // Over the face: left of a->b, b->c and c->a, and within the longest edge's extent
        // (the cut that bounds what rounding can misfile, see the module notes).
        let over_face = v >= 0.0
            && u >= 0.0
            && u <= self.face_length
            && self.cx * v - self.cy * u <= 0.0
            && self.wx * v - self.cy * qu >= 0.0;
        let in_plane = if over_face {
            0.0
        } else {
            on_ab.min(on_ac).min(on_bc)
        };
        (h * h + in_plane) * self.penalty
    }

    /// Squared distances from the packet's points to the triangle.
    #[inline(always)]
    fn distances_squared(
        &self,
        px: &[f32; PACKET],
        py: &[f32; PACKET],
        pz: &[f32; PACKET],
    ) -> [f32; PACKET] {
        let mut out = [0f32; PACKET];
        for k in 0..PACKET {
            out[k] = self.distance_squared(px[k] - self.a.x, py[k] - self.a.y, pz[k] - self.a.z);
        }
        out
    }
}

/// The nearest point of the triangle with `corners` (in the face's order) to `p`, in f64, and
/// the feature it lies on. The same frame construction as the f32 kernel, with f64 rounding.
pub fn project_on_triangle(corners: [DVec3; 3], p: DVec3) -> (DVec3, Feature) {
    let f = Frame::new(corners);
    let ap = p - f.a;
    let (u, v, h) = (ap.dot(f.e1), ap.dot(f.e2), ap.dot(f.n));
    let wx = f.cx - f.length;
    let qu = u - f.length;
    // Strictly inside: a point on an edge or a corner is named by that edge or corner, whose
    // pseudo-normal the gradient on the surface is.
    let over_face = !f.flat
        && v > 0.0
        && u > 0.0
        && u < f.length
        && f.cx * v - f.cy * u < 0.0
        && wx * v - f.cy * qu > 0.0;
    if over_face {
        return (p - f.n * h, Feature::Face);
    }
    let parameter = |along: f64, squared_length: f64| {
        if squared_length > 0.0 {
            (along / squared_length).clamp(0.0, 1.0)
        } else {
            0.0
        }
    };
    // The three edges in the frame's corner order a, b, c: (from, to, t, squared distance).
    let t_ab = parameter(u * f.length, f.length * f.length);
    let t_bc = parameter(qu * wx + v * f.cy, wx * wx + f.cy * f.cy);
    // c -> a, parametrised from c.
    let t_ca = 1.0 - parameter(u * f.cx + v * f.cy, f.cx * f.cx + f.cy * f.cy);
    let in_plane = |x: f64, y: f64| x * x + y * y;
    let candidates = [
        (t_ab, in_plane(u - f.length * t_ab, v)),
        (t_bc, in_plane(qu - wx * t_bc, v - f.cy * t_bc)),
        (
            t_ca,
            in_plane(u - f.cx * (1.0 - t_ca), v - f.cy * (1.0 - t_ca)),
        ),
    ];
    let mut edge = 0;
    for k in 1..3 {
        if candidates[k].1 < candidates[edge].1 {
            edge = k;
        }
    }
    let t = candidates[edge].0;
    // Frame corner r is the face's corner (start + r) % 3, frame edge r its edge (start + r) % 3.
    let from = (f.start + edge) % 3;
    let to = (from + 1) % 3;
    let (point, feature) = if t <= 0.0 {
        (corners[from], Feature::Vertex(from as u8))
    } else if t >= 1.0 {
        (corners[to], Feature::Vertex(to as u8))
    } else {
        (
            corners[from] + (corners[to] - corners[from]) * t,
            Feature::Edge(from as u8),
        )
    };
    (point, feature)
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

        let corners: Vec<[Vector; 3]> =
            order.iter().map(|&t| corners(&faces[t as usize])).collect();
        let framed = corners.iter().map(FramedTriangle::new).collect();
        TriangleBvh {
            nodes,
            framed,
            corners,
            faces: order,
        }
    }

    /// The mesh's face index of the triangle stored at leaf-order `slot`.
    #[inline(always)]
    pub fn face_of(&self, slot: u32) -> u32 {
        self.faces[slot as usize]
    }

    /// The f64 projection of `p` on the triangle at `slot`.
    #[inline]
    fn project(&self, slot: u32, p: DVec3) -> Nearest {
        let corners = self.corners[slot as usize].map(DVec3::from_f32);
        let (point, feature) = project_on_triangle(corners, p);
        Nearest {
            point,
            distance_squared: (point - p).length_squared(),
            slot,
            feature,
        }
    }

    #[inline(always)]
    fn distance_squared(&self, slot: u32, p: Vector) -> f32 {
        let t = &self.framed[slot as usize];
        let d = p - t.a;
        t.distance_squared(d.x, d.y, d.z)
    }

    /// The nearest point of the mesh to `p`. `hint` is a leaf-order slot to start from (the
    /// answer of a nearby query makes a tight first bound); any slot is correct, only speed varies.
    pub fn nearest(&self, query: DVec3, hint: u32) -> Nearest {
        let p = query.to_f32();
        let hint = if (hint as usize) < self.framed.len() {
            hint
        } else {
            0
        };
        // Candidates are ranked by the f32 distance-only test; only the winner is projected in
        // f64, which also names the feature (face, edge, vertex) the sign needs.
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
                    return self.project(best_slot, query);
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
    pub fn nearest_packet(&self, points: &[DVec3; PACKET], hint: u32) -> [Nearest; PACKET] {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            unsafe fn avx512(
                bvh: &TriangleBvh,
                points: &[DVec3; PACKET],
                hint: u32,
            ) -> [Nearest; PACKET] {
                bvh.nearest_packet_lanes(points, hint)
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(
                bvh: &TriangleBvh,
                points: &[DVec3; PACKET],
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
    fn nearest_packet_lanes(&self, points: &[DVec3; PACKET], hint: u32) -> [Nearest; PACKET] {
        let hint = if (hint as usize) < self.framed.len() {
            hint
        } else {
            0
        };
        let px: [f32; PACKET] = std::array::from_fn(|k| points[k].x as f32);
        let py: [f32; PACKET] = std::array::from_fn(|k| points[k].y as f32);
        let pz: [f32; PACKET] = std::array::from_fn(|k| points[k].z as f32);
        let mut best = self.framed[hint as usize].distances_squared(&px, &py, &pz);
        let mut best_slot = [hint; PACKET];
        let mut stack = [0u32; TRAVERSAL_STACK];
        let mut depth = 0usize;
        let mut node = &self.nodes[0];
        loop {
            if node.count > 0 {
                for slot in node.first..node.first + node.count {
                    let d = self.framed[slot as usize].distances_squared(&px, &py, &pz);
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
    // In f64: an f32 area times a triangle count overflows for coordinates near 1e18.
    let area = |lo: Vector, hi: Vector| {
        let d = DVec3::from_f32((hi - lo).max(Vector::ZERO));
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
    let mut right_cost = [0f64; SAH_BINS];
    let mut acc = empty;
    for i in (1..SAH_BINS).rev() {
        acc.lo = acc.lo.min(bins[i].lo);
        acc.hi = acc.hi.max(bins[i].hi);
        acc.count += bins[i].count;
        right_cost[i] = if acc.count > 0 {
            area(acc.lo, acc.hi) * acc.count as f64
        } else {
            0.0
        };
    }
    let mut acc = empty;
    let mut best: Option<(f64, usize)> = None;
    for i in 0..SAH_BINS - 1 {
        acc.lo = acc.lo.min(bins[i].lo);
        acc.hi = acc.hi.max(bins[i].hi);
        acc.count += bins[i].count;
        if acc.count == 0 || acc.count == range.len() {
            continue;
        }
        let cost = area(acc.lo, acc.hi) * acc.count as f64 + right_cost[i + 1];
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

    /// Closest point on a triangle by Voronoi regions (Ericson, Real-Time Collision Detection,
    /// 5.1.5) in f64: an independent reference for the frame-based projection.
    fn ericson(a: DVec3, b: DVec3, c: DVec3, p: DVec3) -> DVec3 {
        let (ab, ac, ap) = (b - a, c - a, p - a);
        let (d1, d2) = (ab.dot(ap), ac.dot(ap));
        if d1 <= 0.0 && d2 <= 0.0 {
            return a;
        }
        let bp = p - b;
        let (d3, d4) = (ab.dot(bp), ac.dot(bp));
        if d3 >= 0.0 && d4 <= d3 {
            return b;
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            return a + ab * (d1 / (d1 - d3));
        }
        let cp = p - c;
        let (d5, d6) = (ab.dot(cp), ac.dot(cp));
        if d6 >= 0.0 && d5 <= d6 {
            return c;
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            return a + ac * (d2 / (d2 - d6));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
            return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
        }
        let denom = 1.0 / (va + vb + vc);
        a + ab * (vb * denom) + ac * (vc * denom)
    }

    fn brute_force(vertices: &[Vector], faces: &[[u32; 3]], p: DVec3) -> f64 {
        faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| DVec3::from_f32(vertices[i as usize]));
                (ericson(a, b, c, p) - p).length_squared()
            })
            .fold(f64::MAX, f64::min)
    }

    fn generator(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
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

    /// The answer's distance equals the brute-force minimum, and is the distance to its own face.
    fn check_answer(
        vertices: &[Vector],
        faces: &[[u32; 3]],
        bvh: &TriangleBvh,
        p: DVec3,
        got: &Nearest,
        tolerance: f64,
    ) {
        let expected = brute_force(vertices, faces, p).sqrt();
        let distance = got.distance_squared.sqrt();
        assert!(
            (distance - expected).abs() <= tolerance,
            "query {p:?}: {distance} vs brute force {expected}"
        );
        assert!(((got.point - p).length_squared().sqrt() - distance).abs() <= 1e-12);
        let face = bvh.face_of(got.slot) as usize;
        let own = brute_force(vertices, &faces[face..face + 1], p).sqrt();
        assert!((own - distance).abs() <= tolerance, "{own} vs {distance}");
    }

    #[test]
    fn nearest_matches_brute_force_from_any_hint() {
        let (vertices, faces) = wavy_grid(30);
        let bvh = TriangleBvh::build(&vertices, &faces);
        let mut uniform = generator(12345);
        for k in 0..500 {
            let p = DVec3::new(
                uniform() * 1.6 - 0.3,
                uniform() * 1.6 - 0.3,
                uniform() - 0.5,
            );
            let got = bvh.nearest(p, (k * 37) as u32 % faces.len() as u32);
            check_answer(&vertices, &faces, &bvh, p, &got, 1e-6);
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
            Vector::new(0.2, 0.8, 0.3),
            Vector::new(0.2, 0.8, 0.3),
            Vector::new(0.2, 0.8, 0.3),
        ]);
        faces.push([base, base + 1, base + 2]);
        faces.push([base + 3, base + 4, base + 5]);
        let mut uniform = generator(777);
        let bvh = TriangleBvh::build(&vertices, &faces);
        for k in 0..100 {
            // Packets of nearby points and, every other time, points spread over the grid.
            let spread = if k % 2 == 0 { 0.05 } else { 1.5 };
            let centre = DVec3::new(uniform(), uniform(), uniform() * 0.8 - 0.3);
            let points: [DVec3; PACKET] = std::array::from_fn(|_| {
                centre + DVec3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * spread
            });
            let answers = bvh.nearest_packet(&points, (k * 53) as u32 % faces.len() as u32);
            for (p, got) in points.iter().zip(&answers) {
                check_answer(&vertices, &faces, &bvh, *p, got, 1e-6);
            }
        }
    }

    /// Thin triangles (the third corner 5e-8 m off the line of the other two, a few of them
    /// exactly flat) scattered in a 0.2 m cube: the f32 barycentric test used to let far ones win.
    #[test]
    fn sliver_and_needle_triangles_match_brute_force() {
        let mut uniform = generator(99);
        let mut vertices = Vec::new();
        let mut faces = Vec::new();
        for t in 0..200u32 {
            let a = DVec3::new(uniform(), uniform(), uniform()) * 0.2;
            let b = a + DVec3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * 0.1;
            let along = uniform() * 1.4 - 0.2; // a needle when the third corner is outside a-b
            let off = any_perpendicular(b - a) * if t % 10 == 0 { 0.0 } else { 5e-8 };
            let c = a + (b - a) * along + off;
            vertices.extend([a, b, c].map(|v| v.to_f32()));
            faces.push([3 * t, 3 * t + 1, 3 * t + 2]);
        }
        let bvh = TriangleBvh::build(&vertices, &faces);
        for k in 0..125 {
            let centre = DVec3::new(uniform(), uniform(), uniform()) * 0.24 - DVec3::splat(0.02);
            let points: [DVec3; PACKET] = std::array::from_fn(|_| {
                centre + DVec3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * 0.02
            });
            let answers = bvh.nearest_packet(&points, k);
            for (p, got) in points.iter().zip(&answers) {
                check_answer(&vertices, &faces, &bvh, *p, got, 1e-6);
            }
            let single = bvh.nearest(points[0], 0);
            check_answer(&vertices, &faces, &bvh, points[0], &single, 1e-6);
        }
    }

    #[test]
    fn projection_names_the_feature_in_the_face_order() {
        let corners = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, 2.0, 0.0),
        ];
        let cases = [
            (DVec3::new(0.2, 0.2, 1.0), Feature::Face),
            (DVec3::new(-1.0, -1.0, 0.0), Feature::Vertex(0)),
            (DVec3::new(2.0, -0.5, 0.0), Feature::Vertex(1)),
            (DVec3::new(0.0, 3.0, 0.5), Feature::Vertex(2)),
            (DVec3::new(0.5, -1.0, 0.0), Feature::Edge(0)),
            (DVec3::new(1.0, 1.0, 0.0), Feature::Edge(1)),
            (DVec3::new(-1.0, 1.0, 0.0), Feature::Edge(2)),
        ];
        for (p, feature) in cases {
            let (point, got) = project_on_triangle(corners, p);
            assert_eq!(got, feature, "{p:?}");
            assert!(
                (point - ericson(corners[0], corners[1], corners[2], p)).length_squared() < 1e-24
            );
        }
    }

    #[test]
    fn degenerate_centroids_still_build_a_shallow_tree() {
        // Many copies of one triangle: every centroid coincides.
        let vertices = vec![Vector::ZERO, Vector::X, Vector::Y];
        let faces = vec![[0, 1, 2]; 1000];
        let bvh = TriangleBvh::build(&vertices, &faces);
        let got = bvh.nearest(DVec3::new(0.2, 0.2, 1.0), 0);
        assert!((got.distance_squared - 1.0).abs() < 1e-12);
    }
}
