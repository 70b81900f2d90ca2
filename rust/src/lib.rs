//! pykin-grasp's compiled geometry core.
//!
//! The geometry modules are plain Rust and know nothing of Python; `bindings` (behind the
//! `python` feature, which maturin enables) is the one file that exposes them as
//! `pykin_grasp._core`.

pub mod bvh;
pub mod coords;
pub mod error;
pub mod hand;
pub mod ik;
pub mod knn;
pub mod mesh;
pub mod parallel;
pub mod skinning;
pub mod volume;
pub mod voxel;

#[cfg(test)]
mod test_shapes;

#[cfg(feature = "python")]
mod bindings;
