//! The one error type of the geometry core. Each message says what was expected, so that the
//! Python layer can pass it on unchanged as a `ValueError`.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    #[error("{what} must have shape {expected}, got {got}")]
    Shape {
        what: &'static str,
        expected: &'static str,
        got: String,
    },
    #[error("{what} must be finite and within ±1e18 m (the core computes in float32, whose squares overflow beyond that): entry {index} is {value}")]
    NonFinite {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error(
        "a mesh needs at least one vertex and one face, got {vertices} vertices and {faces} faces"
    )]
    EmptyMesh { vertices: usize, faces: usize },
    #[error("faces[{face}] = {indices:?} refers to vertex {index}, but vertex indices must lie in [0, {num_vertices})")]
    FaceIndexOutOfRange {
        face: usize,
        indices: [i64; 3],
        index: i64,
        num_vertices: usize,
    },
    #[error(
        "faces[{face}] = {indices:?} is degenerate: a face needs three distinct vertex indices"
    )]
    DegenerateFace { face: usize, indices: [i64; 3] },
    #[error("{what} needs a watertight mesh (every edge shared by exactly two faces with opposite orientation); {reason}")]
    NotWatertight { what: &'static str, reason: String },
    #[error("pitch must be a finite number > 0 (metres), got {0}")]
    InvalidPitch(f64),
    #[error("pitch {pitch} m would need {cells} voxel columns over the object (limit {limit}); use a larger pitch")]
    LatticeTooLarge {
        pitch: f64,
        cells: u128,
        limit: u128,
    },
    #[error("{what} needs a solid, a mesh that encloses a volume; {reason}")]
    NotSolid { what: &'static str, reason: String },
    #[error("pitch {pitch} m puts a voxel lattice index out of range: coordinate {coordinate} m is {cells:e} voxels from the origin, where the lattice is anchored (supported: within ±1e15 voxels); use a larger pitch or move the meshes nearer the origin")]
    LatticeOutOfRange {
        pitch: f64,
        coordinate: f64,
        cells: f64,
    },
    #[error(
        "reference points must not be empty: nearest neighbours need at least one reference point"
    )]
    EmptyReference,
}

pub type GeometryResult<T> = Result<T, GeometryError>;
