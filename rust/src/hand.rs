//! The hand-object queries of p3's optimiser (paper eqs. 11-12), asked at each of its steps for
//! the same hands moved a little: the signed distances of the hand vertices to the object, each
//! measured only where it may matter, and the object points inside the hand. Python
//! (`grasp.losses.HandObjectQueries`) keeps the state between steps and joins the answers to
//! torch's graph; why each shortcut is exact is written there.

use crate::coords::check_finite;
use crate::error::{GeometryError, GeometryResult};
use crate::knn::PointTree;
use crate::mesh::Mesh;

/// A placed object as the hand sees it: its mesh in its own frame, the object-to-world
/// rotation (row-major, column vectors) and translation, its bounding box in its own frame.
pub struct PlacedMesh<'a> {
    pub mesh: &'a Mesh,
    pub rotation: [[f32; 3]; 3],
    pub translation: [f32; 3],
    pub low: [f32; 3],
    pub high: [f32; 3],
}

/// What each vertex's signed distance was when last measured (`known`, -inf before the first
/// measurement) and where the vertex was then (`known_at`, world): a signed distance moves no
/// faster than its point, so `known - |v - known_at|` bounds it from below.
pub struct DistanceBounds<'a> {
    pub known: &'a mut [f32],
    pub known_at: &'a mut [[f32; 3]],
}

/// The signed distances (negative inside) of world points to the object and their outward unit
/// directions (world), measured only where needed: a point farther than `near` outside the
/// bounding box takes its box distance (the direction away from the box); a nearer one whose
/// bound is at least `band` keeps the bound (direction zero: no pull); the rest, and the near
/// `always` points, are measured on the mesh and update the bounds. Returns how many were measured.
#[allow(clippy::too_many_arguments)]
pub fn bounded_signed_distances(
    object: &PlacedMesh,
    points: &[[f32; 3]],
    near: f32,
    band: f32,
    always: Option<&[bool]>,
    bounds: &mut DistanceBounds,
    values: &mut [f32],
    directions: &mut [[f32; 3]],
) -> GeometryResult<usize> {
    let n = points.len();
    let expect = |what: &'static str, got: usize| {
        if got == n {
            Ok(())
        } else {
            Err(GeometryError::Shape {
                what,
                expected: "one entry per point",
                got: format!("{got} entries for {n} points"),
            })
        }
    };
    expect("known", bounds.known.len())?;
    expect("known_at", bounds.known_at.len())?;
    if let Some(always) = always {
        expect("always", always.len())?;
    }
    check_finite(points, "points")?;
    let r = &object.rotation;
    let (mut measured, mut local_points) = (Vec::new(), Vec::new());
    for (i, p) in points.iter().enumerate() {
        let d = [0, 1, 2].map(|k| p[k] - object.translation[k]);
        // R^T d: the point in the object's frame
        let local = [0, 1, 2].map(|k| r[0][k] * d[0] + r[1][k] * d[1] + r[2][k] * d[2]);
        let excess = [0, 1, 2]
            .map(|k| (local[k] - object.high[k]).max(0.0) - (object.low[k] - local[k]).max(0.0));
        let outside =
            (excess[0] * excess[0] + excess[1] * excess[1] + excess[2] * excess[2]).sqrt();
        if outside >= near {
            values[i] = outside;
            let unit = excess.map(|e| e / outside.max(1e-30));
            directions[i] =
                [0, 1, 2].map(|k| r[k][0] * unit[0] + r[k][1] * unit[1] + r[k][2] * unit[2]);
            continue;
        }
        let at = bounds.known_at[i];
        let moved =
            ((p[0] - at[0]).powi(2) + (p[1] - at[1]).powi(2) + (p[2] - at[2]).powi(2)).sqrt();
        let bound = bounds.known[i] - moved;
        values[i] = bound;
        directions[i] = [0.0; 3];
        if bound < band || always.is_some_and(|a| a[i]) {
            measured.push(i);
            local_points.push(local);
        }
    }
    if measured.is_empty() {
        return Ok(0);
    }
    let mut signed = vec![0.0f32; measured.len()];
    let mut gradients = vec![[0.0f32; 3]; measured.len()];
    object
        .mesh
        .signed_distance(&local_points, &mut signed, Some(&mut gradients))?;
    for ((&i, &s), g) in measured.iter().zip(&signed).zip(&gradients) {
        values[i] = s;
        directions[i] = [0, 1, 2].map(|k| r[k][0] * g[0] + r[k][1] * g[1] + r[k][2] * g[2]);
        bounds.known[i] = s;
        bounds.known_at[i] = points[i];
    }
    Ok(measured.len())
}

/// Hands posed over T frames, frame by frame (`vertices[t * vertex_count + v]`), with whether
/// each vertex is at the object's surface (its signed distance may be below the band), and the
/// hand's triangles (outward winding).
pub struct PosedHands<'a> {
    pub vertices: &'a [[f32; 3]],
    pub vertex_count: usize,
    pub at_surface: &'a [bool],
    pub faces: &'a [[i64; 3]],
}

impl PosedHands<'_> {
    /// T, after checking that the vertices are T frames of V >= 1 finite points with one
    /// `at_surface` flag each.
    fn frame_count(&self) -> GeometryResult<usize> {
        let (count, v) = (self.vertices.len(), self.vertex_count);
        if v == 0 || count % v != 0 || self.at_surface.len() != count {
            return Err(GeometryError::Shape {
                what: "hand vertices and at_surface",
                expected: "(T, V, 3) and (T, V) with V >= 1",
                got: format!("{count} vertices, {} flags, V = {v}", self.at_surface.len()),
            });
        }
        check_finite(self.vertices, "hand vertices")?;
        Ok(count / v)
    }
}

/// One motion's candidates as compressed rows per frame: frame t's candidate object points (rows
/// of `object_points`) are `points[point_start[t]..point_start[t + 1]]`, the hand vertices that
/// may be their nearest `references[reference_start[t]..reference_start[t + 1]]`.
pub struct FrameCandidates<'a> {
    pub point_start: &'a [i64],
    pub points: &'a [i64],
    pub reference_start: &'a [i64],
    pub references: &'a [i64],
    pub object_points: &'a [[f32; 3]],
}

/// Object point `point[i]` lies inside frame `frame[i]`'s hand, nearest to its vertex `vertex[i]`.
#[derive(Debug, Default, PartialEq)]
pub struct InsidePoints {
    pub frame: Vec<i64>,
    pub point: Vec<i64>,
    pub vertex: Vec<i64>,
}

/// The candidate object points inside each frame's hand: those (1) in the hand's bounding box
/// grown by `tolerance`, (2) whose nearest reference vertex is within `thickness`, (3) behind
/// that vertex's outward (area-weighted) normal, and (4) within `thickness` of a vertex at the
/// surface. The hands are B motions' frames one motion after another, `motions` their B
/// candidates (each motion's frames, T = frames / B, in order).
pub fn object_points_in_hand(
    hands: &PosedHands,
    motions: &[FrameCandidates],
    tolerance: f32,
    thickness: f32,
) -> GeometryResult<InsidePoints> {
    let v_count = hands.vertex_count;
    let frames = hands.frame_count()?;
    if motions.is_empty() || frames % motions.len() != 0 {
        return Err(GeometryError::Shape {
            what: "motions",
            expected: "B >= 1 motions' candidates, B dividing the frame count",
            got: format!("{} for {frames} frames", motions.len()),
        });
    }
    let per_motion = frames / motions.len();
    let ring = VertexRing::new(hands.faces, v_count)?;
    let mut rows = Vec::with_capacity(motions.len());
    for motion in motions {
        check_finite(motion.object_points, "object points")?;
        let points = compressed_rows(
            "point_start/points",
            motion.point_start,
            motion.points,
            per_motion,
            motion.object_points.len(),
        )?;
        let references = compressed_rows(
            "reference_start/references",
            motion.reference_start,
            motion.references,
            per_motion,
            v_count,
        )?;
        rows.push((points, references));
    }
    // frames in parallel (each is independent; the caller's torch runs on one thread), joined
    // in frame order
    let per_frame: Vec<GeometryResult<Vec<(i64, i64)>>> =
        crate::parallel::shared_with_caller(frames, |t| {
            let (motion, (points, references)) = (&motions[t / per_motion], &rows[t / per_motion]);
            let own = t % per_motion;
            inside_one_frame(
                &hands.vertices[t * v_count..(t + 1) * v_count],
                &hands.at_surface[t * v_count..(t + 1) * v_count],
                &ring,
                &motion.references[references[own]..references[own + 1]],
                &motion.points[points[own]..points[own + 1]],
                motion.object_points,
                tolerance,
                thickness,
            )
        });
    let mut found = InsidePoints::default();
    for (t, pairs) in per_frame.into_iter().enumerate() {
        for (point, vertex) in pairs? {
            found.frame.push(t as i64);
            found.point.push(point);
            found.vertex.push(vertex);
        }
    }
    Ok(found)
}

/// One frame of [`object_points_in_hand`]: (object point, nearest vertex) of the points inside.
#[allow(clippy::too_many_arguments)]
fn inside_one_frame(
    hand: &[[f32; 3]],
    at_surface: &[bool],
    ring: &VertexRing,
    references: &[i64],
    points: &[i64],
    object_points: &[[f32; 3]],
    tolerance: f32,
    thickness: f32,
) -> GeometryResult<Vec<(i64, i64)>> {
    let surface: Vec<[f32; 3]> = hand
        .iter()
        .zip(at_surface)
        .filter(|(_, &s)| s)
        .map(|(v, _)| *v)
        .collect();
    if surface.is_empty() || references.is_empty() || points.is_empty() {
        return Ok(Vec::new());
    }
    let (low, high) = bounds(hand);
    let (in_box, queries): (Vec<i64>, Vec<[f32; 3]>) = points
        .iter()
        .map(|&p| (p, object_points[p as usize]))
        .filter(|(_, q)| (0..3).all(|k| q[k] >= low[k] - tolerance && q[k] <= high[k] + tolerance))
        .unzip();
    if in_box.is_empty() {
        return Ok(Vec::new());
    }
    // (2) the nearest reference vertex, (3) behind its normal
    let positions: Vec<[f32; 3]> = references.iter().map(|&v| hand[v as usize]).collect();
    let (mut distance, mut nearest) = (vec![0.0f32; queries.len()], vec![0i64; queries.len()]);
    PointTree::build(&positions)?.query(&queries, &mut distance, &mut nearest)?;
    let mut behind = Vec::new();
    for (i, q) in queries.iter().enumerate() {
        if distance[i] > thickness {
            continue;
        }
        let vertex = references[nearest[i] as usize] as usize;
        let normal = ring.normal(hand, vertex);
        let from = [0, 1, 2].map(|k| q[k] - hand[vertex][k]);
        if from[0] * normal[0] + from[1] * normal[1] + from[2] * normal[2] < 0.0 {
            behind.push((i, vertex));
        }
    }
    if behind.is_empty() {
        return Ok(Vec::new());
    }
    // (4) within reach of a vertex at the surface
    let behind_points: Vec<[f32; 3]> = behind.iter().map(|&(i, _)| queries[i]).collect();
    let (mut reach, mut unused) = (vec![0.0f32; behind.len()], vec![0i64; behind.len()]);
    PointTree::build(&surface)?.query(&behind_points, &mut reach, &mut unused)?;
    Ok(behind
        .iter()
        .zip(&reach)
        .filter(|(_, &r)| r <= thickness)
        .map(|(&(i, vertex), _)| (in_box[i], vertex as i64))
        .collect())
}

/// For the frames `frames` of posed hands (`hands.vertices`, `hands.at_surface` here marking the
/// vertices whose signed distance may be below the band plus `margin`; `near_box[t * V + v]` the
/// vertices within `thickness + margin` of the object's bounding box), the candidates that stay
/// valid while no vertex moves farther than `margin` (`grasp.losses._Candidates`): the object
/// points in the box of the hand grown by the tolerance and of its surface vertices grown by the
/// thickness (each grown by the margin) and within `thickness + margin` of a surface vertex, and
/// as references the vertices near the box. Returns, per requested frame in order, compressed
/// rows (point_start, points, reference_start, references).
#[allow(clippy::too_many_arguments)]
pub fn hand_candidates(
    hands: &PosedHands,
    near_box: &[bool],
    frames: &[i64],
    object_points: &[[f32; 3]],
    tolerance: f32,
    thickness: f32,
    margin: f32,
) -> GeometryResult<CandidateRows> {
    let v_count = hands.vertex_count;
    let total = hands.frame_count()?;
    if near_box.len() != hands.at_surface.len() {
        return Err(GeometryError::Shape {
            what: "near_box",
            expected: "(T, V) flags, as at_surface",
            got: format!(
                "{} flags for {} vertices",
                near_box.len(),
                hands.at_surface.len()
            ),
        });
    }
    if let Some(&bad) = frames.iter().find(|&&t| t < 0 || t as usize >= total) {
        return Err(GeometryError::Shape {
            what: "frames",
            expected: "frame indices within [0, T)",
            got: format!("frame {bad} of T = {total}"),
        });
    }
    check_finite(object_points, "object points")?;
    let per_frame: Vec<GeometryResult<(Vec<i64>, Vec<i64>)>> =
        crate::parallel::shared_with_caller(frames.len(), |i| {
            let t = frames[i];
            let rows = t as usize * v_count..(t as usize + 1) * v_count;
            let (hand, surface_flags, box_flags) = (
                &hands.vertices[rows.clone()],
                &hands.at_surface[rows.clone()],
                &near_box[rows],
            );
            let references: Vec<i64> = (0..v_count as i64)
                .filter(|&v| box_flags[v as usize])
                .collect();
            let surface: Vec<[f32; 3]> = hand
                .iter()
                .zip(surface_flags)
                .filter(|(_, &s)| s)
                .map(|(v, _)| *v)
                .collect();
            if surface.is_empty() || references.is_empty() {
                return Ok((Vec::new(), references));
            }
            let (hand_low, hand_high) = bounds(hand);
            let (surface_low, surface_high) = bounds(&surface);
            let low: [f32; 3] = std::array::from_fn(|k| {
                (hand_low[k] - tolerance).max(surface_low[k] - thickness) - margin
            });
            let high: [f32; 3] = std::array::from_fn(|k| {
                (hand_high[k] + tolerance).min(surface_high[k] + thickness) + margin
            });
            let (mut points, queries): (Vec<i64>, Vec<[f32; 3]>) = object_points
                .iter()
                .enumerate()
                .filter(|(_, q)| (0..3).all(|k| q[k] >= low[k] && q[k] <= high[k]))
                .map(|(p, q)| (p as i64, *q))
                .unzip();
            if !points.is_empty() {
                let (mut reach, mut unused) =
                    (vec![0.0f32; queries.len()], vec![0i64; queries.len()]);
                PointTree::build(&surface)?.query(&queries, &mut reach, &mut unused)?;
                let mut kept = reach.iter().map(|&r| r <= thickness + margin);
                points.retain(|_| kept.next().unwrap_or(false));
            }
            Ok((points, references))
        });
    let (mut point_start, mut points, mut reference_start, mut references) =
        (vec![0i64], Vec::new(), vec![0i64], Vec::new());
    for found in per_frame {
        let (p, r) = found?;
        points.extend(p);
        references.extend(r);
        point_start.push(points.len() as i64);
        reference_start.push(references.len() as i64);
    }
    Ok(CandidateRows {
        point_start,
        points,
        reference_start,
        references,
    })
}

/// [`hand_candidates`]' answer: the rows of [`FrameCandidates`] for the requested frames.
pub struct CandidateRows {
    pub point_start: Vec<i64>,
    pub points: Vec<i64>,
    pub reference_start: Vec<i64>,
    pub references: Vec<i64>,
}

/// The bounding box (low, high) of points.
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let (mut low, mut high) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in points {
        for k in 0..3 {
            low[k] = low[k].min(p[k]);
            high[k] = high[k].max(p[k]);
        }
    }
    (low, high)
}

/// The faces around each vertex, in ascending order: vertex v's are
/// `faces[around[start[v]..start[v + 1]]]`.
struct VertexRing<'a> {
    faces: &'a [[i64; 3]],
    start: Vec<usize>,
    around: Vec<usize>,
}

impl<'a> VertexRing<'a> {
    fn new(faces: &'a [[i64; 3]], vertex_count: usize) -> GeometryResult<Self> {
        let mut start = vec![0usize; vertex_count + 1];
        for (face, corners) in faces.iter().enumerate() {
            for &c in corners {
                if c < 0 || c as usize >= vertex_count {
                    return Err(GeometryError::FaceIndexOutOfRange {
                        face,
                        indices: *corners,
                        index: c,
                        num_vertices: vertex_count,
                    });
                }
                start[c as usize + 1] += 1;
            }
        }
        for v in 0..vertex_count {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut around = vec![0usize; 3 * faces.len()];
        for (face, corners) in faces.iter().enumerate() {
            for &c in corners {
                around[fill[c as usize]] = face;
                fill[c as usize] += 1;
            }
        }
        Ok(VertexRing {
            faces,
            start,
            around,
        })
    }

    /// The area-weighted outward normal (not unit) of `vertex` of a mesh posed as `vertices`.
    fn normal(&self, vertices: &[[f32; 3]], vertex: usize) -> [f32; 3] {
        let mut sum = [0.0f32; 3];
        for &face in &self.around[self.start[vertex]..self.start[vertex + 1]] {
            let [a, b, c] = self.faces[face].map(|i| vertices[i as usize]);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            sum[0] += u[1] * w[2] - u[2] * w[1];
            sum[1] += u[2] * w[0] - u[0] * w[2];
            sum[2] += u[0] * w[1] - u[1] * w[0];
        }
        sum
    }
}

/// Checks compressed rows over `frames` frames (`start` of length frames + 1, from 0, not
/// decreasing, ending at `rows.len()`; every row in [0, limit)) and returns `start` as offsets.
fn compressed_rows(
    what: &'static str,
    start: &[i64],
    rows: &[i64],
    frames: usize,
    limit: usize,
) -> GeometryResult<Vec<usize>> {
    let valid = start.len() == frames + 1
        && start[0] == 0
        && start.windows(2).all(|w| w[0] <= w[1])
        && start[frames] as usize == rows.len()
        && rows.iter().all(|&r| r >= 0 && (r as usize) < limit);
    if !valid {
        return Err(GeometryError::Shape {
            what,
            expected: "per-frame offsets (T + 1,) from 0 to len(rows), not decreasing, and rows within range",
            got: format!("{} offsets for T = {frames}, {} rows, limit {limit}", start.len(), rows.len()),
        });
    }
    Ok(start.iter().map(|&s| s as usize).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_shapes::cuboid;

    #[test]
    fn vertex_normals_point_out_of_a_box() {
        let (vertices, faces) = cuboid([0.0; 3], [1.0; 3]);
        let ring = VertexRing::new(&faces, 8).unwrap();
        for (v, corner) in vertices.iter().enumerate() {
            let n = ring.normal(&vertices, v);
            // each corner's normal points away from the centre along every axis
            for k in 0..3 {
                assert!((n[k] > 0.0) == (corner[k] > 0.5), "vertex {v}: {n:?}");
            }
        }
    }

    /// The four tests one by one against brute force, on points inside, outside and beside a
    /// box "hand" over two frames (the second moved).
    #[test]
    fn inside_points_match_brute_force() {
        let (first, faces) = cuboid([0.0; 3], [0.04, 0.02, 0.02]);
        let second: Vec<[f32; 3]> = first.iter().map(|p| [p[0] + 0.01, p[1], p[2]]).collect();
        let vertices: Vec<[f32; 3]> = first.iter().chain(&second).copied().collect();
        let mut at_surface = vec![false; 16];
        at_surface[0] = true; // frame 0: one corner at the surface; frame 1: none
        let object: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                let f = i as f32;
                [
                    (f * 0.37).sin() * 0.04 + 0.02,
                    (f * 0.73).sin() * 0.02 + 0.01,
                    (f * 0.51).cos() * 0.02 + 0.01,
                ]
            })
            .collect();
        let points: Vec<i64> = (0..400).chain(0..400).collect();
        let references: Vec<i64> = (0..8).chain(0..8).collect();
        let (thickness, tolerance) = (0.025f32, 0.001f32);
        let found = object_points_in_hand(
            &PosedHands {
                vertices: &vertices,
                vertex_count: 8,
                at_surface: &at_surface,
                faces: &faces,
            },
            &[FrameCandidates {
                point_start: &[0, 400, 800],
                points: &points,
                reference_start: &[0, 8, 16],
                references: &references,
                object_points: &object,
            }],
            tolerance,
            thickness,
        )
        .unwrap();
        let ring = VertexRing::new(&faces, 8).unwrap();
        let mut expected = InsidePoints::default();
        let hand = &first;
        for (p, q) in object.iter().enumerate() {
            let in_box =
                (0..3).all(|k| q[k] >= -tolerance && q[k] <= [0.04, 0.02, 0.02][k] + tolerance);
            let d = |v: &[f32; 3]| {
                ((q[0] - v[0]).powi(2) + (q[1] - v[1]).powi(2) + (q[2] - v[2]).powi(2)).sqrt()
            };
            let (vertex, nearest) = (0..8)
                .map(|v| (v, d(&hand[v])))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let n = ring.normal(hand, vertex);
            let behind = (0..3).map(|k| (q[k] - hand[vertex][k]) * n[k]).sum::<f32>() < 0.0;
            if in_box && nearest <= thickness && behind && d(&hand[0]) <= thickness {
                expected.frame.push(0);
                expected.point.push(p as i64);
                expected.vertex.push(vertex as i64);
            }
        }
        assert!(
            !expected.point.is_empty() && expected.point.len() < 400,
            "{} found",
            expected.point.len()
        );
        assert_eq!(found, expected);
    }

    #[test]
    fn bad_rows_are_errors() {
        let (vertices, faces) = cuboid([0.0; 3], [1.0; 3]);
        let hands = PosedHands {
            vertices: &vertices,
            vertex_count: 8,
            at_surface: &[true; 8],
            faces: &faces,
        };
        let object = [[0.5f32; 3]];
        let call = |point_start: &[i64], points: &[i64], references: &[i64]| {
            object_points_in_hand(
                &hands,
                &[FrameCandidates {
                    point_start,
                    points,
                    reference_start: &[0, references.len() as i64],
                    references,
                    object_points: &object,
                }],
                0.0,
                1.0,
            )
        };
        assert!(call(&[0, 1], &[0], &[0, 1]).is_ok());
        assert!(call(&[0, 1], &[1], &[0]).is_err()); // no object point 1
        assert!(call(&[0, 2], &[0], &[0]).is_err()); // offsets past the rows
        assert!(call(&[0, 1], &[0], &[8]).is_err()); // no vertex 8
        let bad_faces = [[0i64, 1, 9]];
        let bad = PosedHands {
            faces: &bad_faces,
            ..hands
        };
        let rows = FrameCandidates {
            point_start: &[0, 0],
            points: &[],
            reference_start: &[0, 0],
            references: &[],
            object_points: &object,
        };
        assert!(object_points_in_hand(&bad, &[rows], 0.0, 1.0).is_err());
        assert!(object_points_in_hand(&hands, &[], 0.0, 1.0).is_err()); // no motion
    }

    #[test]
    fn bounded_distances_measure_only_where_needed() {
        let (vertices, faces) = cuboid([0.0; 3], [0.1; 3]);
        let faces: Vec<[i64; 3]> = faces;
        let mesh = Mesh::new(&vertices, &faces).unwrap();
        // the object turned 90° about z and moved by (1, 0, 0)
        let object = PlacedMesh {
            mesh: &mesh,
            rotation: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [1.0, 0.0, 0.0],
            low: [0.0; 3],
            high: [0.1; 3],
        };
        // world points: far out along -y of the object's frame (world +x), just inside, near outside
        let points = [
            [1.5f32, 0.05, 0.05],
            [0.95, 0.05, 0.05],
            [0.95, 0.05, 0.105],
        ];
        let (mut known, mut known_at) = (vec![f32::NEG_INFINITY; 3], points.to_vec());
        let (mut values, mut directions) = (vec![0.0; 3], vec![[0.0; 3]; 3]);
        let mut bounds = DistanceBounds {
            known: &mut known,
            known_at: &mut known_at,
        };
        let measured = bounded_signed_distances(
            &object,
            &points,
            0.02,
            0.002,
            None,
            &mut bounds,
            &mut values,
            &mut directions,
        )
        .unwrap();
        assert_eq!(measured, 2);
        // world (1.5, 0.05) is local (0.05, -0.5): 0.5 below the box's y = 0 side, pointing world +x
        assert!(
            (values[0] - 0.5).abs() < 1e-6 && (directions[0][0] - 1.0).abs() < 1e-6,
            "{values:?} {directions:?}"
        );
        // world (0.95, 0.05, 0.05) is local (0.05, 0.05, 0.05): 5 cm inside, out through any side
        assert!((values[1] + 0.05).abs() < 1e-6, "{values:?}");
        assert!(
            (values[2] - 0.005).abs() < 1e-6 && (directions[2][2] - 1.0).abs() < 1e-6,
            "{values:?} {directions:?}"
        );
        // unmoved, the measured points now have bounds: the outside one (0.5 cm) is above the
        // band and is not measured again; the inside one is
        let measured = bounded_signed_distances(
            &object,
            &points,
            0.02,
            0.002,
            None,
            &mut bounds,
            &mut values,
            &mut directions,
        )
        .unwrap();
        assert_eq!(measured, 1);
        assert!((values[2] - 0.005).abs() < 1e-6 && directions[2] == [0.0; 3]);
        // unless asked always
        let measured = bounded_signed_distances(
            &object,
            &points,
            0.02,
            0.002,
            Some(&[true, true, true]),
            &mut bounds,
            &mut values,
            &mut directions,
        )
        .unwrap();
        assert_eq!(measured, 2); // the far one is never measured
    }
}
