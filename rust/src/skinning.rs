//! The body–table collision metric's compiled part: per frame, linear blend skinning of the
//! vertices that can reach the box, their deepest signed distance to it, and the triangles near
//! it that a box edge may cross with no vertex inside (those go to python-fcl).
//!
//! Only the vertices that can reach the table are posed, in the frames where they can: a few
//! thousand of a 13.7k-vertex mesh per frame, each carried by two or three bones. Choosing them,
//! skinning them and taking the per-frame minimum is one pass over the vertices per frame here;
//! done in array code around a pair kernel it cost more than the arithmetic (the (frame, vertex)
//! pair lists and the posed copies alone were ~10 MB per sequence).

use rayon::prelude::*;

use crate::error::{GeometryError, GeometryResult};

/// How far (m) a triangle may seem to miss the box and still count as meeting it: the
/// separating-axis test below only filters what fcl is asked about, so it errs towards asking.
const MEET_SLACK_M: f64 = 1e-6;

/// Slack (m) on the patch bound: the weights' sums are 1 only to float32 rounding (~1e-7 of a
/// position within 2 m of the origin).
const PATCH_SLACK_M: f64 = 1e-6;

/// Frames per rayon task (each ~50 us of work: 13.7k reach tests, a few thousand skinned).
const FRAME_RUN: usize = 4;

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
    /// A world point in the box's frame.
    pub fn local(&self, point: [f64; 3]) -> [f64; 3] {
        self.to_local
            .map(|row| row[0] * point[0] + row[1] * point[1] + row[2] * point[2] + row[3])
    }

    /// Signed distance (m, negative inside) of a world point to the box.
    pub fn signed_distance(&self, point: [f64; 3]) -> f64 {
        let mut outside = 0.0;
        let mut largest = f64::NEG_INFINITY;
        for (local, half) in self.local(point).into_iter().zip(self.half) {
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

/// The mesh's triangles and, per vertex, the triangles around it (compressed rows: vertex `v`
/// is a corner of `vertex_faces[face_start[v]..face_start[v + 1]]`), with each triangle's
/// length bound (m): a triangle whose corners are all farther than that from the box cannot
/// meet it.
pub struct Topology<'a> {
    pub faces: &'a [[i64; 3]],
    pub face_start: &'a [i64],
    pub vertex_faces: &'a [i64],
    pub edge_length: &'a [f64],
}

/// Which vertices are posed in a frame: vertex `v` when the signed box distance of its nearest
/// joint in that frame, `joint_distance[frame * joints + nearest_joint[v]]`, is below
/// `vertex_reach[v]` (m).
pub struct Reach<'a> {
    pub joint_distance: &'a [f64],
    pub joints: usize,
    pub nearest_joint: &'a [i64],
    pub vertex_reach: &'a [f64],
}

/// The vertices in patches, for a bound per frame that skips the patches far from the box:
/// patch `p` holds the vertices `vertex[start[p]..start[p + 1]]`, which lie at rest within the
/// ball `sphere[p]` = (centre x, y, z, radius), m, and are carried only by the bones
/// `bone[bone_start[p]..bone_start[p + 1]]`, with non-negative weights that sum to 1 (the
/// caller's contract: the bound rests on it).
///
/// Why it bounds: bone b maps the ball rigidly to a ball of the same radius around M_b c (s_b
/// times it where the transform is not quite a rotation); a posed vertex, a convex combination
/// of its bones' images, lies in the convex hull of those balls, and so within the ball around
/// their centres' mean that holds them all.
pub struct Patches<'a> {
    pub start: &'a [i64],
    pub vertex: &'a [i64],
    pub sphere: &'a [[f64; 4]],
    pub bone_start: &'a [i64],
    pub bone: &'a [i64],
}

/// Per frame, what the box sees of the posed body.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxContacts {
    /// (C,) the smallest signed distance (m, negative inside) of a posed vertex to the box:
    /// exact where negative (a vertex inside); otherwise >= 0, a bound from the vertices that
    /// had to be posed (+inf where none had).
    pub deepest: Vec<f64>,
    /// (K,) the frame of each triangle below, ascending.
    pub triangle_frame: Vec<i64>,
    /// (K,) world corners of the triangles that meet the box in frames with no vertex inside
    /// (deepest >= 0) but one within `close` of it: the ones a box edge may cross.
    pub triangles: Vec<[[f64; 3]; 3]>,
}

fn shape_error<T>(what: &'static str, expected: &'static str, got: String) -> GeometryResult<T> {
    Err(GeometryError::Shape {
        what,
        expected,
        got,
    })
}

fn check_topology(topology: &Topology, vertices: usize) -> GeometryResult<()> {
    let faces = topology.faces.len();
    if let Some((face, corners)) = topology
        .faces
        .iter()
        .enumerate()
        .find(|(_, c)| c.iter().any(|&v| v < 0 || v as usize >= vertices))
    {
        let index = *corners
            .iter()
            .find(|&&v| v < 0 || v as usize >= vertices)
            .expect("found above");
        return Err(GeometryError::FaceIndexOutOfRange {
            face,
            indices: *corners,
            index,
            num_vertices: vertices,
        });
    }
    if topology.edge_length.len() != faces {
        return shape_error(
            "edge_length",
            "(F,), one per face",
            format!("({},) for F = {faces}", topology.edge_length.len()),
        );
    }
    if let Some(index) = topology.edge_length.iter().position(|x| x.is_nan()) {
        return Err(GeometryError::NonFinite {
            what: "edge_length",
            index,
            value: f64::NAN,
        });
    }
    let start = topology.face_start;
    let entries = topology.vertex_faces.len() as i64;
    if start.len() != vertices + 1
        || start[0] != 0
        || start[vertices] != entries
        || start.windows(2).any(|w| w[1] < w[0])
    {
        return shape_error(
            "face_start",
            "(V + 1,) non-decreasing offsets from 0 to len(vertex_faces)",
            format!(
                "({},) for V = {vertices}, len(vertex_faces) = {entries}",
                start.len()
            ),
        );
    }
    if let Some(bad) = topology
        .vertex_faces
        .iter()
        .find(|&&f| f < 0 || f as usize >= faces)
    {
        return shape_error(
            "vertex_faces",
            "face indices in [0, F)",
            format!("{bad} for F = {faces}"),
        );
    }
    Ok(())
}

/// Does the triangle (corners in the box's frame) meet the box [-half, half]? The separating
/// axis test (the box's three axes, the triangle's normal, the nine edge cross products), with
/// `slack` metres of tolerance towards "meets".
pub fn triangle_meets_box(corners: [[f64; 3]; 3], half: [f64; 3], slack: f64) -> bool {
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let separates = |axis: [f64; 3]| {
        let radius = half[0] * axis[0].abs() + half[1] * axis[1].abs() + half[2] * axis[2].abs();
        let reach = radius + slack * dot(axis, axis).sqrt();
        let p = corners.map(|c| dot(axis, c));
        p.iter().copied().fold(f64::INFINITY, f64::min) > reach
            || p.iter().copied().fold(f64::NEG_INFINITY, f64::max) < -reach
    };
    let edges = [
        sub(corners[1], corners[0]),
        sub(corners[2], corners[1]),
        sub(corners[0], corners[2]),
    ];
    let unit = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    if unit.iter().any(|&axis| separates(axis)) || separates(cross(edges[0], edges[1])) {
        return false;
    }
    !unit
        .iter()
        .any(|&axis| edges.iter().any(|&edge| separates(cross(axis, edge))))
}

/// The triangles around the `close` vertices that meet the box, as world corners, into `out`.
/// `corner(v)` gives a vertex's world position and signed box distance, or None where it is
/// not posed (its triangles are then skipped). `faces` is scratch.
fn crossing_triangles(
    topology: &Topology,
    box_frame: &BoxFrame,
    close: &[usize],
    faces: &mut Vec<usize>,
    mut corner: impl FnMut(usize) -> Option<([f64; 3], f64)>,
    out: &mut Vec<[[f64; 3]; 3]>,
) {
    faces.clear();
    for &vertex in close {
        let around = topology.face_start[vertex] as usize..topology.face_start[vertex + 1] as usize;
        faces.extend(topology.vertex_faces[around].iter().map(|&f| f as usize));
    }
    faces.sort_unstable();
    faces.dedup();
    for &face in faces.iter() {
        let ids = topology.faces[face];
        let (Some(a), Some(b), Some(c)) = (
            corner(ids[0] as usize),
            corner(ids[1] as usize),
            corner(ids[2] as usize),
        ) else {
            continue;
        };
        // A triangle whose nearest corner is farther than its own size from the box misses it.
        if a.1.min(b.1).min(c.1) >= topology.edge_length[face] {
            continue;
        }
        let world = [a.0, b.0, c.0];
        if triangle_meets_box(
            world.map(|p| box_frame.local(p)),
            box_frame.half,
            MEET_SLACK_M,
        ) {
            out.push(world);
        }
    }
}

fn check_offsets(
    what: &'static str,
    start: &[i64],
    groups: usize,
    entries: usize,
) -> GeometryResult<()> {
    if start.len() != groups + 1
        || start[0] != 0
        || start[groups] != entries as i64
        || start.windows(2).any(|w| w[1] < w[0])
    {
        return shape_error(
            what,
            "(P + 1,) non-decreasing offsets from 0 to the entries' count",
            format!("({},) for P = {groups} and {entries} entries", start.len()),
        );
    }
    Ok(())
}

fn check_patches(patches: &Patches, vertices: usize, bones: usize) -> GeometryResult<()> {
    let count = patches.sphere.len();
    check_offsets("patch_start", patches.start, count, patches.vertex.len())?;
    check_offsets(
        "patch_bone_start",
        patches.bone_start,
        count,
        patches.bone.len(),
    )?;
    if let Some(bad) = patches
        .vertex
        .iter()
        .find(|&&v| v < 0 || v as usize >= vertices)
    {
        return shape_error(
            "patch_vertex",
            "vertex indices in [0, V)",
            format!("{bad} for V = {vertices}"),
        );
    }
    if let Some(bad) = patches.bone.iter().find(|&&b| b < 0 || b as usize >= bones) {
        return shape_error(
            "patch_bone",
            "bone indices in [0, N)",
            format!("{bad} for N = {bones}"),
        );
    }
    if let Some(index) = patches
        .sphere
        .iter()
        .position(|s| !s.iter().all(|x| x.is_finite()) || s[3] < 0.0)
    {
        return Err(GeometryError::NonFinite {
            what: "patch_sphere (finite, radius >= 0)",
            index,
            value: patches.sphere[index][3],
        });
    }
    Ok(())
}

/// How much a bone's [R | t] can stretch a distance: sqrt of the largest row sum of |R^T R|
/// (a bound on its largest singular value; 1 for a rotation).
fn stretch(m: &[f64; 12]) -> f64 {
    let column = |j: usize| [m[j], m[4 + j], m[8 + j]];
    let gram = |i: usize, j: usize| {
        let (a, b) = (column(i), column(j));
        (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs()
    };
    (0..3)
        .map(|i| gram(i, 0) + gram(i, 1) + gram(i, 2))
        .fold(0.0, f64::max)
        .sqrt()
}

fn apply(m: &[f64; 12], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|axis| {
        let row = &m[axis * 4..axis * 4 + 4];
        row[0] * v[0] + row[1] * v[1] + row[2] * v[2] + row[3]
    })
}

/// A lower bound on the signed box distance of every posed vertex of patch `p` (see [`Patches`]).
fn patch_bound(
    patches: &Patches,
    p: usize,
    transforms: &[[f64; 12]],
    stretches: &[f64],
    box_frame: &BoxFrame,
    centres: &mut Vec<[f64; 3]>,
) -> f64 {
    let bones = &patches.bone[patches.bone_start[p] as usize..patches.bone_start[p + 1] as usize];
    if bones.is_empty() {
        return f64::NEG_INFINITY;
    }
    let [x, y, z, radius] = patches.sphere[p];
    centres.clear();
    let mut mean = [0.0; 3];
    let mut widest: f64 = 0.0;
    for &bone in bones {
        let centre = apply(&transforms[bone as usize], [x, y, z]);
        for k in 0..3 {
            mean[k] += centre[k];
        }
        widest = widest.max(stretches[bone as usize]);
        centres.push(centre);
    }
    let mean = mean.map(|m| m / bones.len() as f64);
    let spread = centres
        .iter()
        .map(|c| {
            ((c[0] - mean[0]).powi(2) + (c[1] - mean[1]).powi(2) + (c[2] - mean[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    box_frame.signed_distance(mean) - spread - widest * radius - PATCH_SLACK_M
}

fn skin(
    rest: &[[f64; 3]],
    weights: &SparseWeights,
    transforms: &[[f64; 12]],
    vertex: usize,
) -> [f64; 3] {
    let v = rest[vertex];
    let mut point = [0.0; 3];
    let entries = weights.start[vertex] as usize..weights.start[vertex + 1] as usize;
    for (&bone, &weight) in weights.bones[entries.clone()]
        .iter()
        .zip(&weights.weights[entries])
    {
        let m = &transforms[bone as usize];
        for (axis, value) in point.iter_mut().enumerate() {
            let row = &m[axis * 4..axis * 4 + 4];
            *value += weight * (row[0] * v[0] + row[1] * v[1] + row[2] * v[2] + row[3]);
        }
    }
    point
}

/// The body against a box in every frame of a sequence: skin the vertices that can be within
/// their triangles' size of the box (within reach of it by their joint, see [`Reach`], in a
/// patch whose bound does not rule it out, see [`Patches`]), take each frame's deepest signed
/// distance, and in frames with no vertex inside, return the triangles that meet the box around
/// the vertices within their triangles' size (`topology.edge_length`) of it. Those triangles'
/// corners are skinned again there (a few hundred vertices at most), so no frame keeps a copy of
/// its posed mesh; a corner that was not posed in the first pass is posed too.
///
/// Args:
///     rest: (V,) rest vertices, m. weights: their sparse skinning weights.
///     transforms: (C * N,) bone transforms [R | t] as 12 row-major numbers, frame-major: the
///         posed vertex is sum_b w_b (R_b v + t_b).
///     bones: N. reach: (C * J,) joint distances and the per-vertex rule. patches: their
///         vertices, rest balls and bones.
#[allow(clippy::too_many_arguments)]
pub fn skinned_box_contacts(
    rest: &[[f64; 3]],
    weights: &SparseWeights,
    transforms: &[[f64; 12]],
    bones: usize,
    reach: &Reach,
    patches: &Patches,
    topology: &Topology,
    box_frame: &BoxFrame,
) -> GeometryResult<BoxContacts> {
    let vertices = rest.len();
    check_weights(weights, vertices, bones)?;
    check_topology(topology, vertices)?;
    check_patches(patches, vertices, bones)?;
    if bones == 0 || !transforms.len().is_multiple_of(bones) {
        return shape_error(
            "transforms",
            "(C, N, 3, 4) with N >= 1",
            format!("{} transforms for N = {bones}", transforms.len()),
        );
    }
    let frames = transforms.len() / bones;
    if reach.joints == 0 || reach.joint_distance.len() != frames * reach.joints {
        return shape_error(
            "joint_distance",
            "(C, J) with J >= 1, C as in transforms",
            format!(
                "{} entries for C = {frames}, J = {}",
                reach.joint_distance.len(),
                reach.joints
            ),
        );
    }
    if reach.nearest_joint.len() != vertices || reach.vertex_reach.len() != vertices {
        return shape_error(
            "nearest_joint and vertex_reach",
            "(V,) each",
            format!(
                "({},) and ({},) for V = {vertices}",
                reach.nearest_joint.len(),
                reach.vertex_reach.len()
            ),
        );
    }
    if let Some(bad) = reach
        .nearest_joint
        .iter()
        .find(|&&j| j < 0 || j as usize >= reach.joints)
    {
        return shape_error(
            "nearest_joint",
            "joint indices in [0, J)",
            format!("{bad} for J = {}", reach.joints),
        );
    }
    crate::coords::check_finite(rest, "rest vertices")?;
    if let Some(index) = transforms.iter().flatten().position(|x| !x.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "transforms",
            index,
            value: transforms[index / 12][index % 12],
        });
    }
    // A vertex matters while it is within the size of a triangle around it (a triangle that
    // meets the box has every corner within its own size of it); a patch while any vertex does.
    let vertex_close: Vec<f64> = (0..vertices).map(|v| vertex_close(topology, v)).collect();
    let patch_close: Vec<f64> = (0..patches.sphere.len())
        .map(|p| {
            patches.vertex[patches.start[p] as usize..patches.start[p + 1] as usize]
                .iter()
                .map(|&v| vertex_close[v as usize])
                .fold(0.0, f64::max)
        })
        .collect();
    // Each patch's joints with the farthest reach of its vertices on them (one joint for the
    // patches metrics.scene builds): a patch none of whose joints is within that reach is
    // skipped before its bound is computed.
    let mut joint_start = vec![0usize];
    let mut joint_reach: Vec<(usize, f64)> = Vec::new();
    for p in 0..patches.sphere.len() {
        let first = joint_reach.len();
        for &v in &patches.vertex[patches.start[p] as usize..patches.start[p + 1] as usize] {
            let (joint, far) = (
                reach.nearest_joint[v as usize] as usize,
                reach.vertex_reach[v as usize],
            );
            match joint_reach[first..].iter_mut().find(|(j, _)| *j == joint) {
                Some(entry) => entry.1 = entry.1.max(far),
                None => joint_reach.push((joint, far)),
            }
        }
        joint_start.push(joint_reach.len());
    }
    let per_frame: Vec<(f64, Vec<[[f64; 3]; 3]>)> = (0..frames)
        .into_par_iter()
        .with_min_len(FRAME_RUN)
        .map(|frame| {
            let frame_transforms = &transforms[frame * bones..(frame + 1) * bones];
            let joint_distance =
                &reach.joint_distance[frame * reach.joints..(frame + 1) * reach.joints];
            let stretches: Vec<f64> = frame_transforms.iter().map(stretch).collect();
            let mut centres = Vec::new();
            let mut deepest = f64::INFINITY;
            let mut close_vertices = Vec::new();
            for (patch, &close) in patch_close.iter().enumerate() {
                let members = &patches.vertex
                    [patches.start[patch] as usize..patches.start[patch + 1] as usize];
                let within = joint_reach[joint_start[patch]..joint_start[patch + 1]]
                    .iter()
                    .any(|&(joint, far)| joint_distance[joint] < far);
                if !within
                    || patch_bound(
                        patches,
                        patch,
                        frame_transforms,
                        &stretches,
                        box_frame,
                        &mut centres,
                    ) >= close
                {
                    continue;
                }
                for &vertex in members {
                    let vertex = vertex as usize;
                    if joint_distance[reach.nearest_joint[vertex] as usize]
                        >= reach.vertex_reach[vertex]
                    {
                        continue;
                    }
                    let distance =
                        box_frame.signed_distance(skin(rest, weights, frame_transforms, vertex));
                    deepest = deepest.min(distance);
                    if distance < vertex_close[vertex] {
                        close_vertices.push(vertex);
                    }
                }
            }
            let mut triangles = Vec::new();
            // A vertex inside settles the frame; otherwise only a box edge through a triangle
            // near the box can still collide.
            if deepest >= 0.0 && !close_vertices.is_empty() {
                crossing_triangles(
                    topology,
                    box_frame,
                    &close_vertices,
                    &mut Vec::new(),
                    |v| {
                        let point = skin(rest, weights, frame_transforms, v);
                        Some((point, box_frame.signed_distance(point)))
                    },
                    &mut triangles,
                );
            }
            (deepest, triangles)
        })
        .collect();
    let mut contacts = BoxContacts {
        deepest: Vec::with_capacity(frames),
        triangle_frame: Vec::new(),
        triangles: Vec::new(),
    };
    for (frame, (deepest, triangles)) in per_frame.into_iter().enumerate() {
        contacts.deepest.push(deepest);
        contacts
            .triangle_frame
            .extend(std::iter::repeat_n(frame as i64, triangles.len()));
        contacts.triangles.extend(triangles);
    }
    Ok(contacts)
}

/// The largest `edge_length` of the triangles around a vertex.
fn vertex_close(topology: &Topology, vertex: usize) -> f64 {
    let around = topology.face_start[vertex] as usize..topology.face_start[vertex + 1] as usize;
    topology.vertex_faces[around]
        .iter()
        .map(|&face| topology.edge_length[face as usize])
        .fold(0.0, f64::max)
}

/// One frame's already posed vertices (`vertex_ids`, world `positions`) against a box: the
/// deepest signed distance (+inf for no vertex) and, if no vertex is inside, the triangles of
/// posed corners that meet the box around the vertices within their triangles' size of it (as
/// in [`skinned_box_contacts`], without posing on demand). For bodies posed outside the core.
pub fn posed_box_contacts(
    vertex_ids: &[i64],
    positions: &[[f64; 3]],
    topology: &Topology,
    box_frame: &BoxFrame,
) -> GeometryResult<(f64, Vec<[[f64; 3]; 3]>)> {
    let vertices = topology.face_start.len().saturating_sub(1);
    check_topology(topology, vertices)?;
    if vertex_ids.len() != positions.len() {
        return shape_error(
            "vertex_ids and vertices",
            "the same length (M,)",
            format!("{} and {}", vertex_ids.len(), positions.len()),
        );
    }
    if let Some(bad) = vertex_ids
        .iter()
        .find(|&&v| v < 0 || v as usize >= vertices)
    {
        return shape_error(
            "vertex_ids",
            "vertex indices in [0, V)",
            format!("{bad} for V = {vertices}"),
        );
    }
    crate::coords::check_finite(positions, "vertices")?;
    let distance: Vec<f64> = positions
        .iter()
        .map(|&p| box_frame.signed_distance(p))
        .collect();
    let deepest = distance.iter().copied().fold(f64::INFINITY, f64::min);
    let mut slot = vec![u32::MAX; vertices];
    let mut close_vertices = Vec::new();
    for (index, &vertex) in vertex_ids.iter().enumerate() {
        slot[vertex as usize] = index as u32;
        if distance[index] < vertex_close(topology, vertex as usize) {
            close_vertices.push(vertex as usize);
        }
    }
    let mut triangles = Vec::new();
    if deepest >= 0.0 && !close_vertices.is_empty() {
        crossing_triangles(
            topology,
            box_frame,
            &close_vertices,
            &mut Vec::new(),
            |v| {
                let index = slot[v] as usize;
                (index < positions.len()).then(|| (positions[index], distance[index]))
            },
            &mut triangles,
        );
    }
    Ok((deepest, triangles))
}

/// A bone tree for [`bone_transforms`]: `order` lists every bone once, each after its parent
/// (`parent[root] = -1`, the root first); bone `b` turns by pose rotation `slot[b]` (a slot
/// `S`, one past the pose's rotations, turns it by the identity), its head sits at `offset[b]`
/// in its parent's world-aligned frame at the identity pose, at `head[b]` on the rest mesh, and
/// its skinning frame is its world rotation times `rotation_offset[b]` (row-major 3 x 3).
pub struct BoneTree<'a> {
    pub order: &'a [i64],
    pub parent: &'a [i64],
    pub slot: &'a [i64],
    pub offset: &'a [[f64; 3]],
    pub head: &'a [[f64; 3]],
    pub rotation_offset: &'a [[f64; 9]],
}

fn check_tree(tree: &BoneTree, slots: usize) -> GeometryResult<()> {
    let bones = tree.order.len();
    if [
        tree.parent.len(),
        tree.slot.len(),
        tree.offset.len(),
        tree.head.len(),
        tree.rotation_offset.len(),
    ]
    .iter()
    .any(|&n| n != bones)
        || bones == 0
    {
        return shape_error(
            "order, parent, slot_of_bone, offsets, heads and rotation_offsets",
            "the same length N >= 1",
            format!("{} bones in order", bones),
        );
    }
    let mut seen = vec![false; bones];
    for (position, &bone) in tree.order.iter().enumerate() {
        let valid_bone = bone >= 0 && (bone as usize) < bones && !seen[bone as usize];
        let parent = if valid_bone {
            tree.parent[bone as usize]
        } else {
            -2
        };
        let valid_parent = if position == 0 {
            parent == -1
        } else {
            parent >= 0 && (parent as usize) < bones && seen[parent as usize]
        };
        if !valid_bone || !valid_parent {
            return shape_error(
                "order and parent",
                "every bone once, the root (parent -1) first, each after its parent",
                format!("bone {bone} at position {position} with parent {parent}"),
            );
        }
        seen[bone as usize] = true;
    }
    if let Some(bad) = tree.slot.iter().find(|&&s| s < 0 || s as usize > slots) {
        return shape_error(
            "slot_of_bone",
            "pose rotation indices in [0, S] (S: the identity)",
            format!("{bad} for S = {slots}"),
        );
    }
    crate::coords::check_finite(tree.offset, "offsets")?;
    crate::coords::check_finite(tree.head, "heads")?;
    if let Some(index) = tree
        .rotation_offset
        .iter()
        .flatten()
        .position(|x| !x.is_finite())
    {
        return Err(GeometryError::NonFinite {
            what: "rotation_offsets",
            index,
            value: tree.rotation_offset[index / 9][index % 9],
        });
    }
    Ok(())
}

fn matmul(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut m = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            m[i * 3 + j] = (0..3).map(|k| a[i * 3 + k] * b[k * 3 + j]).sum();
        }
    }
    m
}

fn rotate(a: &[f64; 9], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i * 3] * v[0] + a[i * 3 + 1] * v[1] + a[i * 3 + 2] * v[2])
}

/// The skinning transform [R | t] (12 row-major numbers) of every bone in every frame, as
/// `ShapedBody.bone_transforms` computes it: world rotations G_c = G_parent D_c down the tree
/// (the root's G = D_root), heads p_c = p_parent + G_parent o_c (the root's = `root[frame]`),
/// R_c = G_c S_c and t_c = p_c - R_c h_c.
///
/// Args:
///     rotations: (C * S,) the frames' pose rotations D (row-major 3 x 3), frame-major.
///     slots: S. tree: the bones. root: (C,) the root's head per frame, m.
/// Returns:
///     (C * N,) transforms, frame-major.
pub fn bone_transforms(
    rotations: &[[f64; 9]],
    slots: usize,
    tree: &BoneTree,
    root: &[[f64; 3]],
) -> GeometryResult<Vec<[f64; 12]>> {
    check_tree(tree, slots)?;
    let frames = root.len();
    if rotations.len() != frames * slots {
        return shape_error(
            "rotations",
            "(C, S, 3, 3), C as in root",
            format!(
                "{} rotations for C = {frames}, S = {slots}",
                rotations.len()
            ),
        );
    }
    if let Some(index) = rotations.iter().flatten().position(|x| !x.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "rotations",
            index,
            value: rotations[index / 9][index % 9],
        });
    }
    crate::coords::check_finite(root, "root")?;
    const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let bones = tree.order.len();
    let mut out = vec![[0.0; 12]; frames * bones];
    let mut world = vec![(IDENTITY, [0.0; 3]); bones];
    for (frame, transforms) in out.chunks_mut(bones).enumerate() {
        let pose = &rotations[frame * slots..(frame + 1) * slots];
        for &bone in tree.order {
            let bone = bone as usize;
            let slot = tree.slot[bone] as usize;
            let local = if slot < slots { &pose[slot] } else { &IDENTITY };
            let (rotation, head) = match tree.parent[bone] {
                -1 => (*local, root[frame]),
                parent => {
                    let (parent_rotation, parent_head) = &world[parent as usize];
                    let step = rotate(parent_rotation, tree.offset[bone]);
                    (
                        matmul(parent_rotation, local),
                        [0, 1, 2].map(|k| parent_head[k] + step[k]),
                    )
                }
            };
            world[bone] = (rotation, head);
            let skin = matmul(&rotation, &tree.rotation_offset[bone]);
            let moved = rotate(&skin, tree.head[bone]);
            let m = &mut transforms[bone];
            for i in 0..3 {
                m[i * 4..i * 4 + 3].copy_from_slice(&skin[i * 3..i * 3 + 3]);
                m[i * 4 + 3] = head[i] - moved[i];
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotation_z(angle: f64, t: [f64; 3]) -> [f64; 12] {
        let (s, c) = angle.sin_cos();
        [c, -s, 0.0, t[0], s, c, 0.0, t[1], 0.0, 0.0, 1.0, t[2]]
    }

    fn rotation_y(angle: f64, t: [f64; 3]) -> [f64; 12] {
        let (s, c) = angle.sin_cos();
        [c, 0.0, s, t[0], 0.0, 1.0, 0.0, t[1], -s, 0.0, c, t[2]]
    }

    fn axis_box(centre: [f64; 3], half: [f64; 3]) -> BoxFrame {
        BoxFrame {
            to_local: [
                [1.0, 0.0, 0.0, -centre[0]],
                [0.0, 1.0, 0.0, -centre[1]],
                [0.0, 0.0, 1.0, -centre[2]],
            ],
            half,
        }
    }

    /// A small random stream (xorshift), for the brute-force comparisons.
    struct Stream(u64);
    impl Stream {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn point(&mut self, scale: f64) -> [f64; 3] {
            [0; 3].map(|_| scale * (2.0 * self.uniform() - 1.0))
        }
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
        assert_eq!(skin(&rest, &weights, &frame0, 0), [1.0, 0.0, 0.0]);
        // half of (0, 2, 0) and half of the quarter turn of it lifted by 1: (-2, 0, 1)
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12);
        assert!(close(skin(&rest, &weights, &frame0, 1), [-1.0, 1.0, 0.5]));
        assert!(close(skin(&rest, &weights, &frame1, 1), [0.5, 2.0, 1.5]));
    }

    #[test]
    fn bone_transforms_follow_the_tree() {
        // a root and a child 1 m up along z; the child turns a quarter about z, the root moves
        let quarter = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let tree = BoneTree {
            order: &[0, 1],
            parent: &[-1, 0],
            slot: &[1, 0], // the root: the identity slot; the child: rotation 0
            offset: &[[0.0; 3], [0.0, 0.0, 1.0]],
            head: &[[0.0; 3], [0.0, 0.0, 1.0]],
            rotation_offset: &[identity, identity],
        };
        let out = bone_transforms(&[quarter], 1, &tree, &[[2.0, 0.0, 0.0]]).unwrap();
        // root: a translation by (2, 0, 0)
        assert_eq!(
            out[0],
            [1.0, 0.0, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        );
        // child: a rest point (1, 0, 1) turns about the child's head (0, 0, 1) to (0, 1, 1),
        // then moves with the root to (2, 1, 1)
        let point = [1.0, 0.0, 1.0];
        let posed = [0, 1, 2].map(|i| {
            let row = &out[1][i * 4..i * 4 + 4];
            row[0] * point[0] + row[1] * point[1] + row[2] * point[2] + row[3]
        });
        assert!(
            posed
                .iter()
                .zip([2.0, 1.0, 1.0])
                .all(|(a, b)| (a - b).abs() < 1e-12),
            "{posed:?}"
        );
        let child_first = BoneTree {
            order: &[1, 0],
            ..tree
        };
        assert!(bone_transforms(&[quarter], 1, &child_first, &[[0.0; 3]]).is_err());
        let far_slot = BoneTree {
            slot: &[2, 0],
            ..tree
        };
        assert!(bone_transforms(&[quarter], 1, &far_slot, &[[0.0; 3]]).is_err());
        assert!(bone_transforms(&[quarter, quarter], 1, &tree, &[[0.0; 3]]).is_err());
        assert!(bone_transforms(&[[f64::NAN; 9]], 1, &tree, &[[0.0; 3]]).is_err());
    }

    #[test]
    fn box_distance_is_negative_inside() {
        let moved = axis_box([1.0, 0.0, 0.0], [0.5, 1.0, 2.0]);
        assert!((moved.signed_distance([1.1, 0.0, 0.0]) + 0.4).abs() < 1e-12);
        assert!((moved.signed_distance([2.0, 0.0, 0.0]) - 0.5).abs() < 1e-12);
        let outside = (0.5f64.powi(2) * 2.0).sqrt();
        assert!((moved.signed_distance([2.0, 1.5, 0.0]) - outside).abs() < 1e-12);
    }

    #[test]
    fn a_box_edge_through_a_triangle_with_no_corner_inside_meets_it() {
        let half = [0.4, 0.3, 0.2];
        // the top front edge runs along x at (y, z) = (-0.3, 0.2); the corners sit in front of
        // the front face and above the top face
        let s = 0.05;
        let corners = [
            [-s, -0.3 - s, 0.2 - s],
            [s, -0.3 - s, 0.2 - s],
            [0.0, -0.3 + 2.0 * s, 0.2 + 0.5 * s],
        ];
        let unit = axis_box([0.0; 3], half);
        assert!(corners.iter().all(|&c| unit.signed_distance(c) > 0.0));
        assert!(triangle_meets_box(corners, half, 0.0));
        let clear = corners.map(|c| [c[0], c[1] - 0.01 - s, c[2] + 0.01 + s]);
        assert!(!triangle_meets_box(clear, half, 0.0));
        // its bounding box overlaps the box's corner region, its plane passes outside
        // (all three corners on the plane x + y + z = 0.95, beyond the box's corner at 0.9)
        let diagonal = [[0.6, 0.25, 0.1], [0.35, 0.5, 0.1], [0.35, 0.25, 0.35]];
        assert!(!triangle_meets_box(diagonal, half, 0.0));
    }

    #[test]
    fn the_separating_axis_test_agrees_with_sampling() {
        let half = [0.3, 0.2, 0.1];
        let unit = axis_box([0.0; 3], half);
        let mut stream = Stream(7);
        let (mut meets, mut misses) = (0, 0);
        for _ in 0..3000 {
            let centre = stream.point(0.45);
            let corners = [0; 3].map(|_| {
                let offset = stream.point(0.15);
                [0, 1, 2].map(|k| centre[k] + offset[k])
            });
            // the triangle's closest sample to the box, on a fine barycentric grid
            let steps = 60;
            let mut closest = f64::INFINITY;
            for i in 0..=steps {
                for j in 0..=steps - i {
                    let (a, b) = (i as f64 / steps as f64, j as f64 / steps as f64);
                    let p = [0, 1, 2].map(|k| {
                        corners[0][k]
                            + a * (corners[1][k] - corners[0][k])
                            + b * (corners[2][k] - corners[0][k])
                    });
                    closest = closest.min(unit.signed_distance(p));
                }
            }
            let size = corners
                .iter()
                .map(|c| {
                    let d = [0, 1, 2].map(|k| c[k] - corners[0][k]);
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
                })
                .fold(0.0, f64::max);
            let resolution = 2.0 * size / steps as f64;
            let verdict = triangle_meets_box(corners, half, 0.0);
            if closest < 0.0 {
                assert!(verdict, "{corners:?} has a point inside");
            }
            if closest > resolution {
                assert!(!verdict, "{corners:?} is {closest} m away");
            }
            if verdict {
                meets += 1
            } else {
                misses += 1
            }
        }
        assert!(meets > 300 && misses > 300, "{meets} {misses}");
    }

    /// A 6 x 6 vertex sheet in z = 0 over [0, 0.5]^2, two triangles a cell, each vertex blended
    /// between a fixed bone 0 and a moving bone 1 by its x.
    struct Sheet {
        rest: Vec<[f64; 3]>,
        faces: Vec<[i64; 3]>,
        start: Vec<i64>,
        bones: Vec<i64>,
        weights: Vec<f64>,
        face_start: Vec<i64>,
        vertex_faces: Vec<i64>,
        edge_length: Vec<f64>,
    }

    fn sheet() -> Sheet {
        let n = 6;
        let rest: Vec<[f64; 3]> = (0..n * n)
            .map(|i| [0.1 * (i % n) as f64, 0.1 * (i / n) as f64, 0.0])
            .collect();
        let mut faces = Vec::new();
        for row in 0..n - 1 {
            for col in 0..n - 1 {
                let v = (row * n + col) as i64;
                let n = n as i64;
                faces.push([v, v + 1, v + n + 1]);
                faces.push([v, v + n + 1, v + n]);
            }
        }
        let (mut start, mut bones, mut weights) = (vec![0i64], Vec::new(), Vec::new());
        for v in &rest {
            let a = v[0] / 0.5;
            bones.extend([0, 1]);
            weights.extend([1.0 - a, a]);
            start.push(bones.len() as i64);
        }
        let mut face_start = vec![0i64];
        let mut vertex_faces = Vec::new();
        for v in 0..rest.len() as i64 {
            for (f, corners) in faces.iter().enumerate() {
                if corners.contains(&v) {
                    vertex_faces.push(f as i64);
                }
            }
            face_start.push(vertex_faces.len() as i64);
        }
        let edge_length = vec![0.15; faces.len()];
        Sheet {
            rest,
            faces,
            start,
            bones,
            weights,
            face_start,
            vertex_faces,
            edge_length,
        }
    }

    /// Consecutive vertex runs of `size` as patches: their bounding balls and bones.
    struct SheetPatches {
        start: Vec<i64>,
        vertex: Vec<i64>,
        sphere: Vec<[f64; 4]>,
        bone_start: Vec<i64>,
        bone: Vec<i64>,
    }

    impl SheetPatches {
        fn patches(&self) -> Patches<'_> {
            Patches {
                start: &self.start,
                vertex: &self.vertex,
                sphere: &self.sphere,
                bone_start: &self.bone_start,
                bone: &self.bone,
            }
        }
    }

    impl Sheet {
        fn patches(&self, size: usize) -> SheetPatches {
            let mut out = SheetPatches {
                start: vec![0],
                vertex: (0..self.rest.len() as i64).collect(),
                sphere: Vec::new(),
                bone_start: vec![0],
                bone: Vec::new(),
            };
            for first in (0..self.rest.len()).step_by(size) {
                let ids = first..(first + size).min(self.rest.len());
                let points = &self.rest[ids.clone()];
                let centre = [0, 1, 2].map(|k| {
                    let (lo, hi) = points
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                            (lo.min(p[k]), hi.max(p[k]))
                        });
                    0.5 * (lo + hi)
                });
                let radius = points
                    .iter()
                    .map(|p| {
                        ((p[0] - centre[0]).powi(2)
                            + (p[1] - centre[1]).powi(2)
                            + (p[2] - centre[2]).powi(2))
                        .sqrt()
                    })
                    .fold(0.0, f64::max);
                out.sphere.push([centre[0], centre[1], centre[2], radius]);
                let mut bones: Vec<i64> = ids
                    .clone()
                    .flat_map(|v| {
                        self.bones[self.start[v] as usize..self.start[v + 1] as usize].to_vec()
                    })
                    .collect();
                bones.sort_unstable();
                bones.dedup();
                out.bone.extend(bones);
                out.start.push(ids.end as i64);
                out.bone_start.push(out.bone.len() as i64);
            }
            out
        }

        fn weights(&self) -> SparseWeights<'_> {
            SparseWeights {
                start: &self.start,
                bones: &self.bones,
                weights: &self.weights,
            }
        }
        fn topology(&self) -> Topology<'_> {
            Topology {
                faces: &self.faces,
                face_start: &self.face_start,
                vertex_faces: &self.vertex_faces,
                edge_length: &self.edge_length,
            }
        }
    }

    #[test]
    fn contacts_match_brute_force_over_the_whole_sheet() {
        let sheet = sheet();
        let weights = sheet.weights();
        let topology = sheet.topology();
        // a slab from x = 0.25 to 0.45 with its top face at z = -0.02; every frame tilts the
        // sheet about y so that it rises with x, and lifts it around the height where its first
        // column inside the slab (rest x = 0.3) passes the top: below it a vertex is inside,
        // just above it only triangles cross the slab's top edge at x = 0.25
        let slab = axis_box([0.35, 0.25, -0.52], [0.1, 0.4, 0.5]);
        let mut stream = Stream(3);
        let frames = 200;
        let transforms: Vec<[f64; 12]> = (0..frames)
            .flat_map(|_| {
                let angle = -0.3 - 0.2 * stream.uniform();
                let lift = -0.02 + 0.3 * angle.sin() + 0.02 * (2.0 * stream.uniform() - 1.0);
                [
                    rotation_y(angle, [0.0, 0.0, lift]),
                    rotation_y(angle + 0.02, [0.0, 0.0, lift + 0.002]),
                ]
            })
            .collect();
        let joints = 1;
        let joint_distance = vec![0.0; frames];
        let nearest = vec![0i64; sheet.rest.len()];
        let everywhere = vec![f64::INFINITY; sheet.rest.len()];
        let reach = Reach {
            joint_distance: &joint_distance,
            joints,
            nearest_joint: &nearest,
            vertex_reach: &everywhere,
        };
        let close = 0.15; // every triangle's edge_length
        let patches = sheet.patches(4);
        let contacts = skinned_box_contacts(
            &sheet.rest,
            &weights,
            &transforms,
            2,
            &reach,
            &patches.patches(),
            &topology,
            &slab,
        )
        .unwrap();
        let (mut inside, mut edge_frames) = (0, 0);
        for frame in 0..frames {
            let frame_transforms = &transforms[frame * 2..frame * 2 + 2];
            let posed: Vec<[f64; 3]> = (0..sheet.rest.len())
                .map(|v| skin(&sheet.rest, &weights, frame_transforms, v))
                .collect();
            let distance: Vec<f64> = posed.iter().map(|&p| slab.signed_distance(p)).collect();
            let deepest = distance.iter().copied().fold(f64::INFINITY, f64::min);
            if deepest < 0.0 {
                assert!((contacts.deepest[frame] - deepest).abs() < 1e-12);
            } else {
                // the patches far from the box were skipped: a bound from the rest
                assert!(contacts.deepest[frame] >= deepest - 1e-12, "frame {frame}");
            }
            let mut expected: Vec<[[f64; 3]; 3]> = Vec::new();
            if deepest >= 0.0 && deepest < close {
                for (f, corners) in sheet.faces.iter().enumerate() {
                    let world = corners.map(|v| posed[v as usize]);
                    let nearest = corners
                        .iter()
                        .map(|&v| distance[v as usize])
                        .fold(f64::INFINITY, f64::min);
                    let near_close = corners.iter().any(|&v| distance[v as usize] < close);
                    if near_close
                        && nearest < sheet.edge_length[f]
                        && triangle_meets_box(world.map(|p| slab.local(p)), slab.half, MEET_SLACK_M)
                    {
                        expected.push(world);
                    }
                }
            }
            let got: Vec<[[f64; 3]; 3]> = contacts
                .triangle_frame
                .iter()
                .zip(&contacts.triangles)
                .filter(|(&f, _)| f == frame as i64)
                .map(|(_, t)| *t)
                .collect();
            assert_eq!(got, expected, "frame {frame}");
            inside += (deepest < 0.0) as usize;
            edge_frames += (!got.is_empty()) as usize;
            // the same frame posed outside the core gives the same answer
            let ids: Vec<i64> = (0..sheet.rest.len() as i64).collect();
            let (alone, triangles) = posed_box_contacts(&ids, &posed, &topology, &slab).unwrap();
            assert_eq!((alone, triangles), (deepest, expected));
        }
        // the motion has frames settled by a vertex and frames left to the triangles
        assert!(inside >= 5 && edge_frames >= 3, "{inside} {edge_frames}");
        // a slab 1 m away: every patch bound rules its vertices out, none is posed
        let away = axis_box([1.35, 0.25, -0.52], [0.1, 0.4, 0.5]);
        let far = skinned_box_contacts(
            &sheet.rest,
            &weights,
            &transforms,
            2,
            &reach,
            &patches.patches(),
            &topology,
            &away,
        )
        .unwrap();
        assert!(far.deepest.iter().all(|d| d.is_infinite()) && far.triangles.is_empty());
    }

    #[test]
    fn only_the_vertices_within_reach_are_posed() {
        let sheet = sheet();
        let slab = axis_box([0.35, 0.25, -0.5], [0.1, 0.4, 0.52]);
        let transforms = [
            rotation_z(0.0, [0.0; 3]),
            rotation_z(0.0, [0.0, 0.0, -0.05]),
        ];
        // two joints; vertices of the sheet's right half (x > 0.25) belong to joint 1, which is
        // out of reach in frame 0 and within it in frame 1
        let nearest: Vec<i64> = sheet.rest.iter().map(|v| (v[0] > 0.25) as i64).collect();
        let joint_distance = [0.0, 1.0, 0.0, -1.0];
        let reach_all = vec![0.5; sheet.rest.len()];
        let reach = Reach {
            joint_distance: &joint_distance,
            joints: 2,
            nearest_joint: &nearest,
            vertex_reach: &reach_all,
        };
        let both: Vec<[f64; 12]> = transforms.iter().chain(&transforms).copied().collect();
        let patches = sheet.patches(6);
        let contacts = skinned_box_contacts(
            &sheet.rest,
            &sheet.weights(),
            &both,
            2,
            &reach,
            &patches.patches(),
            &sheet.topology(),
            &slab,
        )
        .unwrap();
        let deepest_of = |pick: &dyn Fn(usize) -> bool| {
            (0..sheet.rest.len())
                .filter(|&v| pick(v))
                .map(|v| slab.signed_distance(skin(&sheet.rest, &sheet.weights(), &transforms, v)))
                .fold(f64::INFINITY, f64::min)
        };
        // the same pose in both frames: inside where the right half is posed, clear where not
        assert_eq!(contacts.deepest[1], deepest_of(&|_| true));
        assert!(contacts.deepest[1] < 0.0);
        assert!(
            contacts.deepest[0] >= deepest_of(&|v| nearest[v] == 0) && contacts.deepest[0] >= 0.0
        );
    }

    #[test]
    fn the_patch_bound_never_exceeds_a_patch_vertex_distance() {
        let sheet = sheet();
        let weights = sheet.weights();
        let built = sheet.patches(5);
        let patches = built.patches();
        let mut stream = Stream(11);
        let (mut tight, mut trials) = (0, 0);
        for _ in 0..300 {
            // bone 0 anywhere (with a stretch of up to 2 % along its x); bone 1 bent from it
            // by up to 0.5 rad about its y axis, as a joint would
            let mut base = rotation_z(3.0 * stream.uniform(), stream.point(0.5));
            let scale = 1.0 + 0.02 * stream.uniform();
            for row in 0..3 {
                base[row * 4] *= scale;
            }
            let bend = rotation_y(stream.uniform() - 0.5, [0.0; 3]);
            let compose = |a: &[f64; 12], b: &[f64; 12]| {
                let mut m = [0.0; 12];
                for i in 0..3 {
                    for j in 0..4 {
                        m[i * 4 + j] = (0..3).map(|k| a[i * 4 + k] * b[k * 4 + j]).sum::<f64>()
                            + if j == 3 { a[i * 4 + 3] } else { 0.0 };
                    }
                }
                m
            };
            let frame = [base, compose(&base, &bend)];
            let stretches: Vec<f64> = frame.iter().map(stretch).collect();
            let target = axis_box(stream.point(0.6), [0.05 + 0.2 * stream.uniform(); 3]);
            for p in 0..built.sphere.len() {
                let bound = patch_bound(&patches, p, &frame, &stretches, &target, &mut Vec::new());
                let nearest = built.vertex[built.start[p] as usize..built.start[p + 1] as usize]
                    .iter()
                    .map(|&v| {
                        target.signed_distance(skin(&sheet.rest, &weights, &frame, v as usize))
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(bound <= nearest, "patch {p}: bound {bound} above {nearest}");
                trials += 1;
                // within the patch's diameter plus a bend's spread of its centre
                tight += (nearest - bound < 2.0 * built.sphere[p][3] + 0.2) as usize;
            }
        }
        assert!(tight > trials / 2, "{tight} of {trials}"); // and it is not vacuous
    }

    #[test]
    fn refuses_bad_indices_and_weights() {
        let sheet = sheet();
        let slab = axis_box([0.35, 0.25, -0.5], [0.1, 0.4, 0.52]);
        let transforms = [rotation_z(0.0, [0.0; 3]), rotation_z(0.0, [0.0; 3])];
        let nearest = vec![0i64; sheet.rest.len()];
        let reach_all = vec![0.5; sheet.rest.len()];
        let joint_distance = [0.0];
        let good_reach = Reach {
            joint_distance: &joint_distance,
            joints: 1,
            nearest_joint: &nearest,
            vertex_reach: &reach_all,
        };
        let built = sheet.patches(5);
        let good_patches = built.patches();
        let run_with = |weights: &SparseWeights,
                        topology: &Topology,
                        reach: &Reach,
                        patches: &Patches,
                        transforms: &[[f64; 12]]| {
            skinned_box_contacts(
                &sheet.rest,
                weights,
                transforms,
                2,
                reach,
                patches,
                topology,
                &slab,
            )
        };
        let run = |weights: &SparseWeights,
                   topology: &Topology,
                   reach: &Reach,
                   transforms: &[[f64; 12]]| {
            run_with(weights, topology, reach, &good_patches, transforms)
        };
        let mut far_vertex = built.vertex.clone();
        far_vertex[4] = sheet.rest.len() as i64;
        let mut far_bone = built.bone.clone();
        far_bone[0] = 2;
        let mut short = built.start.clone();
        short.pop();
        for bad in [
            Patches {
                vertex: &far_vertex,
                ..built.patches()
            },
            Patches {
                bone: &far_bone,
                ..built.patches()
            },
            Patches {
                start: &short,
                ..built.patches()
            },
        ] {
            let (weights, topology) = (sheet.weights(), sheet.topology());
            assert!(run_with(&weights, &topology, &good_reach, &bad, &transforms).is_err());
        }
        let (weights, topology) = (sheet.weights(), sheet.topology());
        assert!(run(&weights, &topology, &good_reach, &transforms).is_ok());
        let mut bad_bones = sheet.bones.clone();
        bad_bones[3] = 2;
        let bad_bone = SparseWeights {
            bones: &bad_bones,
            ..sheet.weights()
        };
        assert!(run(&bad_bone, &topology, &good_reach, &transforms).is_err());
        let mut nan_weights = sheet.weights.clone();
        nan_weights[0] = f64::NAN;
        let nan = SparseWeights {
            weights: &nan_weights,
            ..sheet.weights()
        };
        assert!(run(&nan, &topology, &good_reach, &transforms).is_err());
        let mut far = sheet.faces.clone();
        far[2][1] = sheet.rest.len() as i64;
        let bad_face = Topology {
            faces: &far,
            ..sheet.topology()
        };
        assert!(run(&weights, &bad_face, &good_reach, &transforms).is_err());
        let mut around = sheet.vertex_faces.clone();
        around[0] = -1;
        let bad_around = Topology {
            vertex_faces: &around,
            ..sheet.topology()
        };
        assert!(run(&weights, &bad_around, &good_reach, &transforms).is_err());
        let bad_joint: Vec<i64> = vec![1; sheet.rest.len()];
        let reach = Reach {
            nearest_joint: &bad_joint,
            ..good_reach
        };
        assert!(run(&weights, &topology, &reach, &transforms).is_err());
        let two_frames = [0.0, 0.0];
        let reach = Reach {
            joint_distance: &two_frames,
            ..good_reach
        };
        assert!(run(&weights, &topology, &reach, &transforms).is_err()); // one frame of transforms
        assert!(run(&weights, &topology, &good_reach, &transforms[..1]).is_err()); // half a frame
        let mut inf = transforms;
        inf[1][3] = f64::INFINITY;
        assert!(run(&weights, &topology, &good_reach, &inf).is_err());
        assert!(posed_box_contacts(&[0, 36], &[[0.0; 3]; 2], &topology, &slab).is_err());
        assert!(posed_box_contacts(&[0], &[[0.0; 3]; 2], &topology, &slab).is_err());
        assert!(posed_box_contacts(&[0], &[[f64::NAN; 3]], &topology, &slab).is_err());
    }
}
