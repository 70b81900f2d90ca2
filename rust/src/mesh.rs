//! A triangle mesh prepared for repeated queries: validated once, its topology (watertightness,
//! face neighbours) found once, and — on first use — its BVH and angle-weighted pseudo-normals
//! built once. Queries take `&self`, so one `Mesh` serves many threads at once.
//!
//! Signs follow the project convention: negative inside the solid, positive outside. The sign of
//! a point is read from the angle-weighted pseudo-normal of the feature (face, edge or vertex)
//! its nearest point lies on (Bærentzen & Aanæs 2005), which is exact for watertight meshes.

use std::sync::{Arc, Mutex, OnceLock};

use parry3d::math::Vector;
use rayon::prelude::*;

use crate::bvh::{Feature, Nearest, TriangleBvh, PACKET};
use crate::coords::{check_finite, to_vector, DVec3, Scalar};
use crate::error::{GeometryError, GeometryResult};
use crate::voxel::SolidVoxels;

/// Queries are handed to rayon in runs of this many consecutive points; inside a run each query
/// starts from the previous answer (consecutive points of a mesh or a path are near each other).
const QUERY_RUN: usize = 64;
const NO_NEIGHBOUR: u32 = u32::MAX;

pub struct Mesh {
    vertices: Vec<Vector>,
    faces: Vec<[u32; 3]>,
    /// Across edge `e` of face `f` (edge `e` joins corners `e` and `(e + 1) % 3`, parry's order).
    neighbours: Vec<[u32; 3]>,
    watertight: Result<(), String>,
    /// Whether every connected part encloses a volume: found on the first query that needs a
    /// sign (a mesh made per frame for voxel volumes never pays for it).
    solid: OnceLock<Result<(), String>>,
    accel: OnceLock<Accel>,
    /// Filled voxelisations of this mesh, one per pitch asked for.
    voxels: Mutex<Vec<(u64, Arc<SolidVoxels>)>>,
}

struct Accel {
    bvh: TriangleBvh,
    face_normals: Vec<Vector>,
    /// Per face, per edge: the sum of the unit normals of the two faces sharing the edge.
    edge_normals: Vec<[Vector; 3]>,
    vertex_normals: Vec<Vector>,
}

/// What the sign query needs beyond the distance.
#[derive(Clone, Copy, Debug)]
pub struct SignedNearest {
    pub nearest: Nearest,
    pub face: u32,
    /// Negative inside, positive outside, 0 on the surface.
    pub signed_distance: f64,
    /// d(signed distance)/d(point): the outward unit direction.
    pub gradient: DVec3,
}

impl Mesh {
    /// Validates and stores the mesh. `vertices` are xyz triples; `faces` index them.
    pub fn new<T: Scalar>(vertices: &[[T; 3]], faces: &[[i64; 3]]) -> GeometryResult<Self> {
        if vertices.is_empty() || faces.is_empty() {
            return Err(GeometryError::EmptyMesh {
                vertices: vertices.len(),
                faces: faces.len(),
            });
        }
        check_finite(vertices, "vertices")?;
        if vertices.len() >= u32::MAX as usize || faces.len() >= u32::MAX as usize / 3 {
            return Err(GeometryError::Shape {
                what: "mesh",
                expected: "fewer than 2^32 vertices and 2^30 faces",
                got: format!("{} vertices, {} faces", vertices.len(), faces.len()),
            });
        }
        let checked_faces = validate_faces(faces, vertices.len())?;
        let vertices: Vec<Vector> = vertices.iter().map(to_vector).collect();
        let (neighbours, watertight) = edge_topology(&checked_faces, vertices.len());
        Ok(Mesh {
            vertices,
            faces: checked_faces,
            neighbours,
            watertight,
            solid: OnceLock::new(),
            accel: OnceLock::new(),
            voxels: Mutex::new(Vec::new()),
        })
    }

    pub fn vertices(&self) -> &[Vector] {
        &self.vertices
    }

    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    pub fn is_watertight(&self) -> bool {
        self.watertight.is_ok()
    }

    /// `Ok` for a watertight mesh, else an error naming `what` needed it and why it is not.
    pub fn require_watertight(&self, what: &'static str) -> GeometryResult<()> {
        self.watertight
            .clone()
            .map_err(|reason| GeometryError::NotWatertight { what, reason })
    }

    /// `Ok` for a watertight mesh whose every connected part encloses a volume (a sign
    /// needs one: two faces back to back pass the edge test but bound nothing).
    pub fn require_solid(&self, what: &'static str) -> GeometryResult<()> {
        self.require_watertight(what)?;
        self.solid
            .get_or_init(|| encloses_volume(&self.vertices, &self.faces, &self.neighbours))
            .clone()
            .map_err(|reason| GeometryError::NotSolid { what, reason })
    }

    fn accel(&self) -> &Accel {
        self.accel.get_or_init(|| {
            let bvh = TriangleBvh::build(&self.vertices, &self.faces);
            let (face_normals, edge_normals, vertex_normals) =
                pseudo_normals(&self.vertices, &self.faces, &self.neighbours);
            Accel {
                bvh,
                face_normals,
                edge_normals,
                vertex_normals,
            }
        })
    }

    /// Builds the BVH and pseudo-normals now rather than on the first query.
    pub fn prepare(&self) {
        self.accel();
    }

    /// Nearest surface points: writes, per query point, the nearest point, its distance and the
    /// index of the face it lies on.
    pub fn closest_points<T: Scalar>(
        &self,
        points: &[[T; 3]],
        closest: &mut [[T; 3]],
        distances: &mut [T],
        faces: &mut [i64],
    ) -> GeometryResult<()> {
        check_finite(points, "points")?;
        let accel = self.accel();
        for_each_query(
            &accel.bvh,
            points,
            |_, nearest| nearest,
            |i, nearest: Nearest| {
                closest[i] = nearest.point.to_xyz();
                distances[i] = T::from_f64(nearest.distance_squared.sqrt());
                faces[i] = accel.bvh.face_of(nearest.slot) as i64;
            },
        );
        Ok(())
    }

    /// The sign and gradient at `p`, whose nearest surface point is `nearest`.
    fn signed_nearest(&self, accel: &Accel, p: DVec3, nearest: Nearest) -> SignedNearest {
        let face = accel.bvh.face_of(nearest.slot);
        let normal = DVec3::from_f32(match nearest.feature {
            Feature::Vertex(corner) => {
                accel.vertex_normals[self.faces[face as usize][corner as usize] as usize]
            }
            Feature::Edge(edge) => accel.edge_normals[face as usize][edge as usize],
            Feature::Face => accel.face_normals[face as usize],
        });
        let offset = p - nearest.point;
        let distance = nearest.distance_squared.sqrt();
        let side = offset.dot(normal);
        let sign = if side > 0.0 {
            1.0
        } else if side < 0.0 {
            -1.0
        } else {
            0.0
        };
        // Off the surface the gradient is the unit offset turned outward; on it, or so near that
        // the offset's direction is only the float32 rounding of the stored vertices (a float64
        // query point on a float32 mesh is that far off), it is the pseudo-normal itself.
        let resolution = 4.0 * f32::EPSILON as f64 * p.x.abs().max(p.y.abs()).max(p.z.abs());
        let gradient = if distance > resolution.max(1e-12) && sign != 0.0 {
            offset * (sign / distance)
        } else {
            normal.normalize_or_zero()
        };
        SignedNearest {
            nearest,
            face,
            signed_distance: sign * distance,
            gradient,
        }
    }

    /// Signed distances (negative inside, positive outside) and, if `gradients` is given, the
    /// outward unit direction d(signed distance)/d(point) of each point.
    pub fn signed_distance<T: Scalar>(
        &self,
        points: &[[T; 3]],
        signed: &mut [T],
        mut gradients: Option<&mut [[T; 3]]>,
    ) -> GeometryResult<()> {
        self.require_solid("signed distance")?;
        check_finite(points, "points")?;
        let accel = self.accel();
        for_each_query(
            &accel.bvh,
            points,
            |p, nearest| {
                let answer = self.signed_nearest(accel, p, nearest);
                (answer.signed_distance, answer.gradient)
            },
            |i, (distance, gradient): (f64, DVec3)| {
                signed[i] = T::from_f64(distance);
                if let Some(gradients) = gradients.as_deref_mut() {
                    gradients[i] = gradient.to_xyz();
                }
            },
        );
        Ok(())
    }

    /// Whether each point lies strictly inside the solid (points on the surface are not).
    pub fn contains<T: Scalar>(
        &self,
        points: &[[T; 3]],
        inside: &mut [bool],
    ) -> GeometryResult<()> {
        self.require_solid("contains")?;
        check_finite(points, "points")?;
        let accel = self.accel();
        for_each_query(
            &accel.bvh,
            points,
            |p, nearest| self.signed_nearest(accel, p, nearest).signed_distance < 0.0,
            |i, is_inside| inside[i] = is_inside,
        );
        Ok(())
    }

    /// The filled voxelisation of this mesh at `pitch`, built on first request and kept.
    pub fn solid_voxels(&self, pitch: f64) -> GeometryResult<Arc<SolidVoxels>> {
        self.require_watertight("voxelisation")?;
        let key = pitch.to_bits();
        // A poisoned lock only means another thread panicked mid-insert; the list is still valid.
        let mut cache = self.voxels.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, voxels)) = cache.iter().find(|(k, _)| *k == key) {
            return Ok(voxels.clone());
        }
        let voxels = Arc::new(SolidVoxels::build(&self.vertices, &self.faces, pitch)?);
        cache.push((key, voxels.clone()));
        Ok(voxels)
    }
}

/// Finds every query point's nearest surface point on all cores, turns it into a result with
/// `answer(point, nearest)`, then hands each result to `write(index, result)` in the caller's
/// order.
///
/// Batches are answered in Morton (Z-curve) order, in runs, [`PACKET`] neighbouring queries
/// per traversal, each packet starting from the slot that answered the previous one:
/// neighbouring queries have neighbouring answers, so the first bound is nearly tight and
/// most of the BVH is pruned at once.
fn for_each_query<T: Scalar, R: Send>(
    bvh: &TriangleBvh,
    points: &[[T; 3]],
    answer: impl Fn(DVec3, Nearest) -> R + Sync,
    mut write: impl FnMut(usize, R),
) {
    if points.is_empty() {
        return;
    }
    let order = coherent_order(points);
    let runs = order.len().div_ceil(QUERY_RUN);
    let answers: Vec<Vec<R>> = crate::parallel::shared_with_caller(runs, |run| {
        let indices = &order[run * QUERY_RUN..((run + 1) * QUERY_RUN).min(order.len())];
        let mut answers = Vec::with_capacity(indices.len());
        let mut hint = 0;
        for indices in indices.chunks(PACKET) {
            // A short last packet repeats its last point in the spare lanes.
            let packet: [DVec3; PACKET] = std::array::from_fn(|k| {
                DVec3::from_xyz(&points[indices[k.min(indices.len() - 1)] as usize])
            });
            let nearest = bvh.nearest_packet(&packet, hint);
            answers.extend((0..indices.len()).map(|k| answer(packet[k], nearest[k])));
            hint = nearest[indices.len() - 1].slot;
        }
        answers
    });
    for (&i, result) in order.iter().zip(answers.into_iter().flatten()) {
        write(i as usize, result);
    }
}

/// Query indices sorted along a Morton curve over the queries' bounding box (10 bits per axis).
fn coherent_order<T: Scalar>(points: &[[T; 3]]) -> Vec<u32> {
    let mut lo = Vector::splat(f32::MAX);
    let mut hi = Vector::splat(f32::MIN);
    for p in points {
        let v = to_vector(p);
        lo = lo.min(v);
        hi = hi.max(v);
    }
    let scale = Vector::splat(1023.0) / (hi - lo).max(Vector::splat(f32::MIN_POSITIVE));
    let spread = |v: u64| {
        // Interleave 10 bits with two zero bits between each.
        let mut x = v & 0x3ff;
        x = (x | (x << 16)) & 0x30000ff;
        x = (x | (x << 8)) & 0x300f00f;
        x = (x | (x << 4)) & 0x30c30c3;
        (x | (x << 2)) & 0x9249249
    };
    let mut keys: Vec<u64> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = (to_vector(p) - lo) * scale;
            let code = spread(q.x as u64) | (spread(q.y as u64) << 1) | (spread(q.z as u64) << 2);
            (code << 32) | i as u64
        })
        .collect();
    if keys.len() > 16384 {
        keys.par_sort_unstable();
    } else {
        keys.sort_unstable();
    }
    keys.into_iter().map(|k| k as u32).collect()
}

pub(crate) fn validate_faces(
    faces: &[[i64; 3]],
    num_vertices: usize,
) -> GeometryResult<Vec<[u32; 3]>> {
    faces
        .iter()
        .enumerate()
        .map(|(face, &indices)| {
            for &index in &indices {
                if index < 0 || index as u64 >= num_vertices as u64 {
                    return Err(GeometryError::FaceIndexOutOfRange {
                        face,
                        indices,
                        index,
                        num_vertices,
                    });
                }
            }
            let [a, b, c] = indices;
            if a == b || b == c || c == a {
                return Err(GeometryError::DegenerateFace { face, indices });
            }
            Ok([a as u32, b as u32, c as u32])
        })
        .collect()
}

/// Face neighbours across each edge, and whether the mesh is watertight: every undirected edge
/// is used by exactly two faces, once in each direction (closed, consistently oriented).
///
/// Linear time: half-edges are bucketed by their smaller vertex (a counting sort), and each
/// bucket, a handful of entries, is matched by its larger vertex.
pub(crate) fn edge_topology(
    faces: &[[u32; 3]],
    num_vertices: usize,
) -> (Vec<[u32; 3]>, Result<(), String>) {
    let mut bucket_start = vec![0u32; num_vertices + 1];
    for face in faces {
        for e in 0..3 {
            bucket_start[face[e].min(face[(e + 1) % 3]) as usize + 1] += 1;
        }
    }
    for v in 0..num_vertices {
        bucket_start[v + 1] += bucket_start[v];
    }
    // (larger vertex, half-edge = 3 * face + edge), grouped by smaller vertex.
    let mut entries = vec![(0u32, 0u32); 3 * faces.len()];
    let mut cursor = bucket_start.clone();
    for (f, face) in faces.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (face[e], face[(e + 1) % 3]);
            let at = &mut cursor[a.min(b) as usize];
            entries[*at as usize] = (a.max(b), (3 * f + e) as u32);
            *at += 1;
        }
    }
    let forward = |half_edge: u32| {
        let face = &faces[half_edge as usize / 3];
        let e = half_edge as usize % 3;
        face[e] < face[(e + 1) % 3]
    };
    let mut neighbours = vec![[NO_NEIGHBOUR; 3]; faces.len()];
    let mut watertight = Ok(());
    for v in 0..num_vertices {
        let bucket = &mut entries[bucket_start[v] as usize..bucket_start[v + 1] as usize];
        bucket.sort_unstable();
        let mut start = 0;
        while start < bucket.len() {
            let other = bucket[start].0;
            let mut end = start + 1;
            while end < bucket.len() && bucket[end].0 == other {
                end += 1;
            }
            let group = &bucket[start..end];
            let problem = match group {
                [(_, h0), (_, h1)] if forward(*h0) != forward(*h1) => {
                    neighbours[*h0 as usize / 3][*h0 as usize % 3] = *h1 / 3;
                    neighbours[*h1 as usize / 3][*h1 as usize % 3] = *h0 / 3;
                    None
                }
                [(_, h)] => Some(format!(
                    "edge ({v}, {other}) of face {} is on a boundary (a hole)",
                    h / 3
                )),
                [_, _] => Some(format!(
                    "edge ({v}, {other}) is used twice in the same direction (inconsistent winding)"
                )),
                _ => Some(format!(
                    "edge ({v}, {other}) is shared by {} faces (non-manifold)",
                    group.len()
                )),
            };
            if let (Some(problem), true) = (problem, watertight.is_ok()) {
                watertight = Err(problem);
            }
            start = end;
        }
    }
    (neighbours, watertight)
}

/// Whether every connected part of a watertight mesh encloses a volume. A part whose mean
/// thickness, 2·|volume| / area, is below 1e-6 of its size (the diagonal of its bounding box;
/// float32 rounding of its corners alone makes ~6e-8) bounds nothing: two faces back to back,
/// or a closed surface folded flat. The signed volume is summed in f64 over tetrahedra from a
/// corner of the part, so a part far from the origin loses nothing to cancellation. A mesh
/// whose total volume is negative is wound inwards (all its signs would come out flipped).
fn encloses_volume(
    vertices: &[Vector],
    faces: &[[u32; 3]],
    neighbours: &[[u32; 3]],
) -> Result<(), String> {
    let at = |i: u32| DVec3::from_f32(vertices[i as usize]);
    let mut part = vec![u32::MAX; faces.len()];
    let mut stack = Vec::new();
    let mut total = 0.0;
    for seed in 0..faces.len() {
        if part[seed] != u32::MAX {
            continue;
        }
        part[seed] = seed as u32;
        stack.push(seed);
        let origin = at(faces[seed][0]);
        let (mut volume, mut area, mut count) = (0.0, 0.0, 0usize);
        let (mut lo, mut hi) = (origin, origin);
        while let Some(f) = stack.pop() {
            count += 1;
            let [a, b, c] = faces[f].map(|i| at(i) - origin);
            let cross = (b - a).cross(c - a);
            volume += a.dot(b.cross(c)) / 6.0;
            area += cross.dot(cross).sqrt() / 2.0;
            lo = lo.min(a + origin).min(b + origin).min(c + origin);
            hi = hi.max(a + origin).max(b + origin).max(c + origin);
            for &across in &neighbours[f] {
                // Watertight: every edge has a neighbour.
                if part[across as usize] == u32::MAX {
                    part[across as usize] = seed as u32;
                    stack.push(across as usize);
                }
            }
        }
        total += volume;
        let size = (hi - lo).length_squared().sqrt();
        if volume.is_nan() || 2.0 * volume.abs() <= 1e-6 * size * area {
            return Err(format!(
                "the part of {count} faces that includes face {seed} encloses no volume \
                 ({volume:.3e} m³ inside {area:.3e} m² of surface: faces back to back, or a \
                 closed surface folded flat)"
            ));
        }
    }
    if total < 0.0 {
        return Err(format!(
            "its faces wind inwards (enclosed volume {total:.3e} m³ is negative): reverse \
             every face's winding so that normals point out by the right-hand rule"
        ));
    }
    Ok(())
}

/// Face unit normals, edge pseudo-normals (sum of the two adjacent face normals) and
/// angle-weighted vertex pseudo-normals. Computed in f64: the sign of a point within float
/// noise of an edge depends on them.
fn pseudo_normals(
    vertices: &[Vector],
    faces: &[[u32; 3]],
    neighbours: &[[u32; 3]],
) -> (Vec<Vector>, Vec<[Vector; 3]>, Vec<Vector>) {
    use crate::coords::DVec3;
    let at = |i: u32| DVec3::from_f32(vertices[i as usize]);
    let unit_normals: Vec<DVec3> = faces
        .iter()
        .map(|f| {
            let (a, b, c) = (at(f[0]), at(f[1]), at(f[2]));
            // A zero-area face has no direction; it then adds nothing to its neighbours' normals.
            (b - a).cross(c - a).normalize_or_zero()
        })
        .collect();
    let mut vertex_normals = vec![DVec3::ZERO; vertices.len()];
    for (f, face) in faces.iter().enumerate() {
        for corner in 0..3 {
            let p = at(face[corner]);
            let u = (at(face[(corner + 1) % 3]) - p).normalize_or_zero();
            let v = (at(face[(corner + 2) % 3]) - p).normalize_or_zero();
            // atan2, not acos of the dot product: acos loses half the digits of the tiny
            // angles at a sliver's sharp corners.
            let angle = u.cross(v).dot(u.cross(v)).sqrt().atan2(u.dot(v));
            vertex_normals[face[corner] as usize] += unit_normals[f] * angle;
        }
    }
    let edge_normals = faces
        .iter()
        .enumerate()
        .map(|(f, _)| {
            std::array::from_fn(|e| {
                let across = neighbours[f][e];
                let other = if across == NO_NEIGHBOUR {
                    DVec3::ZERO
                } else {
                    unit_normals[across as usize]
                };
                (unit_normals[f] + other).to_f32()
            })
        })
        .collect();
    (
        unit_normals.iter().map(|n| n.to_f32()).collect(),
        edge_normals,
        vertex_normals.iter().map(|n| n.to_f32()).collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The unit cube [0, 1]³ as 12 outward-facing triangles.
    fn cube() -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
        crate::test_shapes::cuboid([0.0; 3], [1.0; 3])
    }

    /// Signed distance to the unit cube, negative inside.
    fn cube_sdf(p: [f64; 3]) -> f64 {
        let q: Vec<f64> = p.iter().map(|c| (c - 0.5).abs() - 0.5).collect();
        let outside = q.iter().map(|c| c.max(0.0).powi(2)).sum::<f64>().sqrt();
        outside + q.iter().cloned().fold(f64::MIN, f64::max).min(0.0)
    }

    #[test]
    fn signed_distance_of_a_cube_matches_the_analytic_one() {
        let (vertices, faces) = cube();
        let mesh = Mesh::new(&vertices, &faces).unwrap();
        assert!(mesh.is_watertight());
        let mut points = Vec::new();
        for i in 0..9 {
            for j in 0..9 {
                for k in 0..9 {
                    // Includes points exactly above edges and corners, where the sign comes
                    // from edge and vertex pseudo-normals.
                    points.push([
                        i as f64 * 0.25 - 0.5,
                        j as f64 * 0.25 - 0.5,
                        k as f64 * 0.25 - 0.5 + 0.01,
                    ]);
                }
            }
        }
        let mut signed = vec![0.0; points.len()];
        let mut gradients = vec![[0.0; 3]; points.len()];
        mesh.signed_distance(&points, &mut signed, Some(&mut gradients))
            .unwrap();
        for (p, (s, g)) in points.iter().zip(signed.iter().zip(&gradients)) {
            assert!(
                (s - cube_sdf(*p)).abs() < 1e-6,
                "{p:?}: {s} vs {}",
                cube_sdf(*p)
            );
            let length = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
            assert!((length - 1.0).abs() < 1e-5);
        }
        let mut inside = vec![false; points.len()];
        mesh.contains(&points, &mut inside).unwrap();
        for (p, is_inside) in points.iter().zip(&inside) {
            assert_eq!(*is_inside, cube_sdf(*p) < 0.0, "{p:?}");
        }
    }

    #[test]
    fn open_or_misoriented_meshes_are_not_watertight() {
        let (vertices, mut faces) = cube();
        let open = Mesh::new(&vertices, &faces[1..]).unwrap();
        assert!(!open.is_watertight());
        let mut signed = [0.0];
        let err = open
            .signed_distance(&[[0.5, 0.5, 0.5]], &mut signed, None)
            .unwrap_err();
        assert!(matches!(err, GeometryError::NotWatertight { .. }));
        faces[0] = [faces[0][0], faces[0][2], faces[0][1]];
        let flipped = Mesh::new(&vertices, &faces).unwrap();
        assert!(!flipped.is_watertight());
    }

    #[test]
    fn bad_faces_and_coordinates_are_named() {
        let (vertices, faces) = cube();
        let mut bad = faces.clone();
        bad[3] = [0, 8, 1];
        assert!(matches!(
            Mesh::new(&vertices, &bad),
            Err(GeometryError::FaceIndexOutOfRange {
                face: 3,
                index: 8,
                ..
            })
        ));
        bad[3] = [1, 1, 2];
        assert!(matches!(
            Mesh::new(&vertices, &bad),
            Err(GeometryError::DegenerateFace { face: 3, .. })
        ));
        let mut nan = vertices.clone();
        nan[2][1] = f64::NAN;
        assert!(matches!(
            Mesh::new(&nan, &faces),
            Err(GeometryError::NonFinite { index: 2, .. })
        ));
        let empty: Vec<[f64; 3]> = Vec::new();
        assert!(matches!(
            Mesh::new(&empty, &faces),
            Err(GeometryError::EmptyMesh { .. })
        ));
    }

    #[test]
    fn faces_back_to_back_or_wound_inwards_are_not_solids() {
        let vertices = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let pair = Mesh::new(&vertices, &[[0, 1, 2], [0, 2, 1]]).unwrap();
        assert!(pair.is_watertight());
        let mut signed = [0.0];
        let err = pair
            .signed_distance(&[[0.2, 0.2, 2.0]], &mut signed, None)
            .unwrap_err();
        assert!(matches!(err, GeometryError::NotSolid { .. }), "{err}");
        assert!(err.to_string().contains("encloses no volume"));
        let (vertices, faces) = cube();
        let inverted: Vec<[i64; 3]> = faces.iter().map(|f| [f[0], f[2], f[1]]).collect();
        let err = Mesh::new(&vertices, &inverted)
            .unwrap()
            .require_solid("a sign")
            .unwrap_err();
        assert!(err.to_string().contains("wind inwards"), "{err}");
        Mesh::new(&vertices, &faces)
            .unwrap()
            .require_solid("a sign")
            .unwrap();
    }

    #[test]
    fn coordinates_beyond_the_supported_range_are_refused() {
        let (vertices, faces) = cube();
        let huge: Vec<[f64; 3]> = vertices.iter().map(|v| v.map(|c| c * 1e20)).collect();
        assert!(matches!(
            Mesh::new(&huge, &faces),
            Err(GeometryError::NonFinite { .. })
        ));
        let scaled: Vec<[f64; 3]> = vertices.iter().map(|v| v.map(|c| c * 1e17)).collect();
        let mesh = Mesh::new(&scaled, &faces).unwrap();
        let mut signed = [0.0f64];
        mesh.signed_distance(&[[0.5e17, 0.5e17, 3e17]], &mut signed, None)
            .unwrap();
        assert!((signed[0] - 2e17).abs() < 1e11, "{}", signed[0]);
        let far: Vec<[f64; 3]> = vertices.iter().map(|v| [v[0], v[1], v[2] + 1e16]).collect();
        let far = Mesh::new(&far, &faces).unwrap();
        assert!(matches!(
            far.solid_voxels(0.001),
            Err(GeometryError::LatticeOutOfRange { .. })
        ));
    }
}
