//! Intersection volume of two watertight solids by voxels: the object's filled voxelisation
//! (cached on the object per pitch) counted inside the other solid, times pitch³.

use rayon::prelude::*;

use crate::coords::{check_finite, DVec3, Scalar};
use crate::error::{GeometryError, GeometryResult};
use crate::mesh::{edge_topology, validate_faces, Mesh};
use crate::voxel::{check_pitch, Scratch};

/// Volume (m³) of the part of `object`'s voxelised solid (voxels of side `pitch`, filled) whose
/// voxel centres lie inside `solid`. Both meshes must be watertight.
pub fn intersection_volume(solid: &Mesh, object: &Mesh, pitch: f64) -> GeometryResult<f64> {
    check_pitch(pitch)?;
    solid.require_watertight("intersection volume (first mesh)")?;
    let voxels = object.solid_voxels(pitch)?;
    let vertices = solid.vertices();
    let inside = voxels.count_inside(
        |i| DVec3::from_f32(vertices[i as usize]),
        solid.faces(),
        &mut Scratch::default(),
    );
    Ok(inside as f64 * pitch.powi(3))
}

/// [`intersection_volume`] for every frame of one moving mesh: `frames` holds `T` frames of
/// `num_vertices` xyz triples each, all sharing `faces`. Returns one volume (m³) per frame.
pub fn intersection_volumes<T: Scalar>(
    frames: &[[T; 3]],
    num_vertices: usize,
    faces: &[[i64; 3]],
    object: &Mesh,
    pitch: f64,
) -> GeometryResult<Vec<f64>> {
    check_pitch(pitch)?;
    if num_vertices == 0 || faces.is_empty() {
        return Err(GeometryError::EmptyMesh {
            vertices: num_vertices,
            faces: faces.len(),
        });
    }
    if !frames.len().is_multiple_of(num_vertices) {
        return Err(GeometryError::Shape {
            what: "frames_vertices",
            expected: "(T, V, 3)",
            got: format!(
                "{} points, not a multiple of V = {num_vertices}",
                frames.len()
            ),
        });
    }
    check_finite(frames, "frames_vertices")?;
    let faces = validate_faces(faces, num_vertices)?;
    // The topology is shared by all frames, so one check covers them.
    edge_topology(&faces, num_vertices)
        .1
        .map_err(|reason| GeometryError::NotWatertight {
            what: "intersection volume (frames mesh)",
            reason,
        })?;
    let voxels = object.solid_voxels(pitch)?;
    let cell = pitch.powi(3);
    Ok(frames
        .par_chunks(num_vertices)
        .map_init(Scratch::default, |scratch, frame| {
            let vertex = |i: u32| {
                let [x, y, z] = frame[i as usize];
                DVec3::new(x.to_f64(), y.to_f64(), z.to_f64())
            };
            voxels.count_inside(vertex, &faces, scratch) as f64 * cell
        })
        .collect())
}
