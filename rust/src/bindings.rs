//! The Python bindings: argument checks, zero-copy input, GIL release, error mapping.
//! Nothing here computes geometry; it calls the pure-Rust modules of this crate.
//!
//! Every binding's body runs inside [`guarded`], the one panic guard: a Rust panic anywhere in
//! a call (argument handling, the GIL-free computation, building the results) comes back as a
//! `RuntimeError`, never as pyo3's `PanicException` (a `BaseException` that `except
//! Exception` does not catch).
//!
//! Inputs are read in place (zero-copy) with the GIL released, so the code assumes that no
//! other thread modifies an input array during a call. That is what the module declares to
//! free-threaded CPython: `gil_used = true` (pyo3 0.30 would otherwise declare the module
//! GIL-free), so importing it there re-enables the GIL rather than claiming a thread safety
//! the zero-copy reads do not have.

use pyo3::prelude::*;

// ---------------------------------------------------------------------------------------------
// Geometry core: Mesh queries (mesh.rs, bvh.rs), voxel volumes (voxel.rs, volume.rs), nearest
// neighbours (knn.rs). The Python wrappers in pykin_grasp/geometry/ make inputs C-contiguous
// with the right dtype first; the checks here are the second line, so that nothing reaching
// the core directly can scramble memory or crash.
// ---------------------------------------------------------------------------------------------

use std::panic::{catch_unwind, AssertUnwindSafe};

use numpy::ndarray::Array2;
use numpy::{Element, IntoPyArray, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::types::PyTuple;

use crate::coords::Scalar;
use crate::error::{GeometryError, GeometryResult};
use crate::knn::PointTree;
use crate::mesh::Mesh;

fn geometry_error(error: GeometryError) -> PyErr {
    PyValueError::new_err(error.to_string())
}

/// The panic guard every binding's body runs through: a Rust panic comes back as a
/// `RuntimeError` instead of unwinding into pyo3, which would raise `PanicException`.
/// (A panic inside [`detached`] unwinds through `Python::detach`, which re-attaches the
/// thread on the way, and is caught here.)
fn guarded<T>(body: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(result) => result,
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            Err(PyRuntimeError::new_err(format!(
                "internal error in pykin_grasp._core (please report it): {message}"
            )))
        }
    }
}

/// Runs `work` with the GIL released (inside the caller's [`guarded`] body).
fn detached<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> GeometryResult<T> + Send,
) -> PyResult<T> {
    py.detach(work).map_err(geometry_error)
}

fn describe(value: &Bound<'_, PyAny>) -> String {
    match (value.getattr("dtype"), value.getattr("shape")) {
        (Ok(dtype), Ok(shape)) => format!("an array of dtype {dtype} and shape {shape}"),
        _ => value
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "an object".into()),
    }
}

enum Coordinates2<'py> {
    F32(PyReadonlyArray2<'py, f32>),
    F64(PyReadonlyArray2<'py, f64>),
}

fn coordinates2<'py>(name: &str, value: &Bound<'py, PyAny>) -> PyResult<Coordinates2<'py>> {
    if let Ok(array) = value.extract::<PyReadonlyArray2<'py, f32>>() {
        Ok(Coordinates2::F32(array))
    } else if let Ok(array) = value.extract::<PyReadonlyArray2<'py, f64>>() {
        Ok(Coordinates2::F64(array))
    } else {
        Err(PyTypeError::new_err(format!(
            "{name} must be a float32 or float64 numpy array of shape (N, 3), got {}",
            describe(value)
        )))
    }
}

/// Zero-copy view of a C-contiguous (N, 3) array as xyz triples. `as_slice` alone would also
/// accept a Fortran-ordered array and read it scrambled, hence the explicit C-order check.
fn triples<'a, T: Element>(
    name: &str,
    array: &'a PyReadonlyArray2<'_, T>,
) -> PyResult<&'a [[T; 3]]> {
    let shape = array.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape (N, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    if shape[0] > 0 && !array.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name} must be C-contiguous (use numpy.ascontiguousarray)"
        )));
    }
    let flat = array.as_slice().map_err(|_| {
        PyValueError::new_err(format!("{name} must be an aligned, C-contiguous array"))
    })?;
    Ok(flat.as_chunks::<3>().0)
}

fn face_triples<'a>(array: &'a PyReadonlyArray2<'_, i64>) -> PyResult<&'a [[i64; 3]]> {
    triples("faces", array)
}

fn faces_array<'py>(value: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArray2<'py, i64>> {
    value.extract::<PyReadonlyArray2<'py, i64>>().map_err(|_| {
        PyTypeError::new_err(format!(
            "faces must be an int64 numpy array of shape (F, 3), got {}",
            describe(value)
        ))
    })
}

fn xyz_array<'py, T: Element + Scalar>(py: Python<'py>, rows: Vec<[T; 3]>) -> Bound<'py, PyAny> {
    let n = rows.len();
    Array2::from_shape_vec((n, 3), rows.into_flattened())
        .expect("n rows of 3 fill an (n, 3) array")
        .into_pyarray(py)
        .into_any()
}

/// A triangle mesh with its query structures (see pykin_grasp.geometry.Mesh).
#[pyclass(name = "Mesh", module = "pykin_grasp._core", frozen)]
struct PyMesh {
    mesh: Mesh,
}

fn closest_points_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    mesh: &Mesh,
    points: &[[T; 3]],
) -> PyResult<Bound<'py, PyTuple>> {
    let n = points.len();
    let zero = T::from_f32(0.0);
    let mut closest = vec![[zero; 3]; n];
    let mut distances = vec![zero; n];
    let mut faces = vec![0i64; n];
    detached(py, || {
        mesh.closest_points(points, &mut closest, &mut distances, &mut faces)
    })?;
    PyTuple::new(
        py,
        [
            xyz_array(py, closest),
            distances.into_pyarray(py).into_any(),
            faces.into_pyarray(py).into_any(),
        ],
    )
}

fn signed_distance_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    mesh: &Mesh,
    points: &[[T; 3]],
    with_gradient: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let n = points.len();
    let zero = T::from_f32(0.0);
    let mut signed = vec![zero; n];
    if with_gradient {
        let mut gradients = vec![[zero; 3]; n];
        detached(py, || {
            mesh.signed_distance(points, &mut signed, Some(&mut gradients))
        })?;
        Ok(PyTuple::new(
            py,
            [signed.into_pyarray(py).into_any(), xyz_array(py, gradients)],
        )?
        .into_any())
    } else {
        detached(py, || mesh.signed_distance(points, &mut signed, None))?;
        Ok(signed.into_pyarray(py).into_any())
    }
}

fn contains_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    mesh: &Mesh,
    points: &[[T; 3]],
) -> PyResult<Bound<'py, PyAny>> {
    let mut inside = vec![false; points.len()];
    detached(py, || mesh.contains(points, &mut inside))?;
    Ok(inside.into_pyarray(py).into_any())
}

#[pymethods]
impl PyMesh {
    /// Mesh(vertices: (V, 3) float32|float64, faces: (F, 3) int64), both C-contiguous.
    #[new]
    fn new(
        py: Python<'_>,
        vertices: &Bound<'_, PyAny>,
        faces: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        guarded(|| {
            let faces = faces_array(faces)?;
            let faces = face_triples(&faces)?;
            let mesh = match coordinates2("vertices", vertices)? {
                Coordinates2::F32(v) => {
                    let v = triples("vertices", &v)?;
                    detached(py, || Mesh::new(v, faces))?
                }
                Coordinates2::F64(v) => {
                    let v = triples("vertices", &v)?;
                    detached(py, || Mesh::new(v, faces))?
                }
            };
            Ok(PyMesh { mesh })
        })
    }

    #[getter]
    fn is_watertight(&self) -> PyResult<bool> {
        guarded(|| Ok(self.mesh.is_watertight()))
    }

    /// Why the mesh is not watertight, or None if it is.
    #[getter]
    fn watertight_problem(&self) -> PyResult<Option<String>> {
        guarded(|| {
            Ok({
                self.mesh
                    .require_watertight("a sign")
                    .err()
                    .map(|e| e.to_string())
            })
        })
    }

    /// Why the mesh is not a solid (not watertight, or a part that encloses no volume), or
    /// None if it is one.
    #[getter]
    fn solid_problem(&self) -> PyResult<Option<String>> {
        guarded(|| {
            Ok(self
                .mesh
                .require_solid("a sign")
                .err()
                .map(|e| e.to_string()))
        })
    }

    #[getter]
    fn num_vertices(&self) -> PyResult<usize> {
        guarded(|| Ok(self.mesh.vertices().len()))
    }

    #[getter]
    fn num_faces(&self) -> PyResult<usize> {
        guarded(|| Ok(self.mesh.faces().len()))
    }

    /// The stored vertices, (V, 3) float32 (a copy).
    fn vertices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        guarded(|| {
            Ok({
                let rows: Vec<[f32; 3]> = self
                    .mesh
                    .vertices()
                    .iter()
                    .map(|v| [v.x, v.y, v.z])
                    .collect();
                xyz_array(py, rows)
            })
        })
    }

    /// The stored faces, (F, 3) int64 (a copy).
    fn faces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        guarded(|| {
            Ok({
                let rows: Vec<[i64; 3]> = self
                    .mesh
                    .faces()
                    .iter()
                    .map(|f| [f[0] as i64, f[1] as i64, f[2] as i64])
                    .collect();
                let n = rows.len();
                Array2::from_shape_vec((n, 3), rows.into_flattened())
                    .expect("n rows of 3 fill an (n, 3) array")
                    .into_pyarray(py)
                    .into_any()
            })
        })
    }

    /// Builds the BVH and pseudo-normals now (otherwise the first query does).
    fn prepare(&self, py: Python<'_>) -> PyResult<()> {
        guarded(|| {
            detached(py, || {
                self.mesh.prepare();
                Ok(())
            })
        })
    }

    /// closest_points(points (N, 3)) -> (closest (N, 3), distances (N,), faces (N,) int64)
    fn closest_points<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        guarded(|| match coordinates2("points", points)? {
            Coordinates2::F32(p) => closest_points_typed(py, &self.mesh, triples("points", &p)?),
            Coordinates2::F64(p) => closest_points_typed(py, &self.mesh, triples("points", &p)?),
        })
    }

    /// signed_distance(points (N, 3), with_gradient=False) -> (N,) [, gradient (N, 3)];
    /// negative inside, positive outside.
    #[pyo3(signature = (points, with_gradient = false))]
    fn signed_distance<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        with_gradient: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        guarded(|| match coordinates2("points", points)? {
            Coordinates2::F32(p) => {
                signed_distance_typed(py, &self.mesh, triples("points", &p)?, with_gradient)
            }
            Coordinates2::F64(p) => {
                signed_distance_typed(py, &self.mesh, triples("points", &p)?, with_gradient)
            }
        })
    }

    /// contains(points (N, 3)) -> (N,) bool, strictly inside.
    fn contains<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        guarded(|| match coordinates2("points", points)? {
            Coordinates2::F32(p) => contains_typed(py, &self.mesh, triples("points", &p)?),
            Coordinates2::F64(p) => contains_typed(py, &self.mesh, triples("points", &p)?),
        })
    }

    /// bounded_signed_distances(points (N, 3) f32 world, rotation (3, 3) f32, translation (3,)
    /// f32, low (3,) f32, high (3,) f32, near, band, always (N,) bool | None, known (N,) f32,
    /// known_at (N, 3) f32) -> (values (N,) f32, directions (N, 3) f32 world, measured int):
    /// signed distances of points to this mesh placed in the world, measured only where they
    /// may be below `band` (rust/src/hand.rs); `known` and `known_at` are updated in place.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (points, rotation, translation, low, high, near, band, always, known, known_at))]
    fn bounded_signed_distances<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f32>,
        rotation: PyReadonlyArray2<'py, f32>,
        translation: numpy::PyReadonlyArray1<'py, f32>,
        low: numpy::PyReadonlyArray1<'py, f32>,
        high: numpy::PyReadonlyArray1<'py, f32>,
        near: f32,
        band: f32,
        always: Option<numpy::PyReadonlyArray1<'py, bool>>,
        mut known: numpy::PyReadwriteArray1<'py, f32>,
        mut known_at: numpy::PyReadwriteArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        use crate::hand::{DistanceBounds, PlacedMesh};
        guarded(|| {
            let points = rows::<3, _, _>("points", &points, &[3], "(N, 3) float32")?;
            let rotation = rows::<3, _, _>("rotation", &rotation, &[3], "(3, 3) float32")?;
            let vector =
                |name: &str, array: &numpy::PyReadonlyArray1<'py, f32>| -> PyResult<[f32; 3]> {
                    contiguous_slice(name, array)?
                        .try_into()
                        .map_err(|_| PyValueError::new_err(format!("{name} must have shape (3,)")))
                };
            let object = PlacedMesh {
                mesh: &self.mesh,
                rotation: rotation
                    .try_into()
                    .map_err(|_| PyValueError::new_err("rotation must have shape (3, 3)"))?,
                translation: vector("translation", &translation)?,
                low: vector("low", &low)?,
                high: vector("high", &high)?,
            };
            let always = always
                .as_ref()
                .map(|a| contiguous_slice("always", a))
                .transpose()?;
            let known = known.as_slice_mut().map_err(|_| {
                PyValueError::new_err("known must be a C-contiguous (N,) float32 array")
            })?;
            let known_at = known_at
                .as_slice_mut()
                .ok()
                .filter(|flat| flat.len() % 3 == 0)
                .map(|flat| flat.as_chunks_mut::<3>().0)
                .ok_or_else(|| {
                    PyValueError::new_err("known_at must be a C-contiguous (N, 3) float32 array")
                })?;
            let n = points.len();
            let (mut values, mut directions) = (vec![0.0f32; n], vec![[0.0f32; 3]; n]);
            let measured = detached(py, || {
                let mut bounds = DistanceBounds { known, known_at };
                crate::hand::bounded_signed_distances(
                    &object,
                    points,
                    near,
                    band,
                    always,
                    &mut bounds,
                    &mut values,
                    &mut directions,
                )
            })?;
            PyTuple::new(
                py,
                [
                    values.into_pyarray(py).into_any(),
                    xyz_array(py, directions),
                    measured.into_pyobject(py)?.into_any(),
                ],
            )
        })
    }

    /// Volume (m³) of this mesh's filled voxelisation at `pitch` (m).
    fn voxel_volume(&self, py: Python<'_>, pitch: f64) -> PyResult<f64> {
        guarded(|| detached(py, || Ok(self.mesh.solid_voxels(pitch)?.volume())))
    }
}

/// intersection_volume(solid, object, pitch) -> m³ of object's voxels inside solid.
#[pyfunction]
fn intersection_volume(
    py: Python<'_>,
    solid: &PyMesh,
    object: &PyMesh,
    pitch: f64,
) -> PyResult<f64> {
    guarded(|| {
        detached(py, || {
            crate::volume::intersection_volume(&solid.mesh, &object.mesh, pitch)
        })
    })
}

fn intersection_volumes_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    frames: &PyReadonlyArray3<'_, T>,
    faces: &[[i64; 3]],
    object: &Mesh,
    pitch: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let shape = frames.shape().to_vec();
    if shape[2] != 3 {
        return Err(PyValueError::new_err(format!(
            "frames_vertices must have shape (T, V, 3), got {shape:?}"
        )));
    }
    if shape[0] * shape[1] > 0 && !frames.is_c_contiguous() {
        return Err(PyValueError::new_err(
            "frames_vertices must be C-contiguous (use numpy.ascontiguousarray)",
        ));
    }
    if shape[0] == 0 {
        return Ok(Vec::<f64>::new().into_pyarray(py).into_any());
    }
    let flat = frames.as_slice().map_err(|_| {
        PyValueError::new_err("frames_vertices must be an aligned, C-contiguous array")
    })?;
    let points = flat.as_chunks::<3>().0;
    let volumes = detached(py, || {
        crate::volume::intersection_volumes(points, shape[1], faces, object, pitch)
    })?;
    Ok(volumes.into_pyarray(py).into_any())
}

/// intersection_volumes(frames_vertices (T, V, 3), faces (F, 3) int64, object, pitch) -> (T,) m³.
#[pyfunction]
fn intersection_volumes<'py>(
    py: Python<'py>,
    frames_vertices: &Bound<'py, PyAny>,
    faces: &Bound<'py, PyAny>,
    object: &PyMesh,
    pitch: f64,
) -> PyResult<Bound<'py, PyAny>> {
    guarded(|| {
        let faces = faces_array(faces)?;
        let faces = face_triples(&faces)?;
        if let Ok(frames) = frames_vertices.extract::<PyReadonlyArray3<'py, f32>>() {
            intersection_volumes_typed(py, &frames, faces, &object.mesh, pitch)
        } else if let Ok(frames) = frames_vertices.extract::<PyReadonlyArray3<'py, f64>>() {
            intersection_volumes_typed(py, &frames, faces, &object.mesh, pitch)
        } else {
            Err(PyTypeError::new_err(format!(
            "frames_vertices must be a float32 or float64 numpy array of shape (T, V, 3), got {}",
            describe(frames_vertices)
        )))
        }
    })
}

fn nearest_neighbors_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    query: &[[T; 3]],
    reference: &[[T; 3]],
) -> PyResult<Bound<'py, PyTuple>> {
    let mut distances = vec![T::from_f32(0.0); query.len()];
    let mut indices = vec![0i64; query.len()];
    detached(py, || {
        PointTree::build(reference)?.query(query, &mut distances, &mut indices)
    })?;
    PyTuple::new(
        py,
        [
            distances.into_pyarray(py).into_any(),
            indices.into_pyarray(py).into_any(),
        ],
    )
}

/// nearest_neighbors(query (N, 3), reference (M, 3), same dtype) -> (distances (N,), indices (N,)).
#[pyfunction]
fn nearest_neighbors<'py>(
    py: Python<'py>,
    query: &Bound<'py, PyAny>,
    reference: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    guarded(|| {
        match (
            coordinates2("query", query)?,
            coordinates2("reference", reference)?,
        ) {
            (Coordinates2::F32(q), Coordinates2::F32(r)) => {
                nearest_neighbors_typed(py, triples("query", &q)?, triples("reference", &r)?)
            }
            (Coordinates2::F64(q), Coordinates2::F64(r)) => {
                nearest_neighbors_typed(py, triples("query", &q)?, triples("reference", &r)?)
            }
            _ => Err(PyTypeError::new_err(
                "query and reference must have the same dtype (both float32 or both float64)",
            )),
        }
    })
}

fn chamfer_typed<'py, T: Element + Scalar>(
    py: Python<'py>,
    a: &[[T; 3]],
    b: &[[T; 3]],
) -> PyResult<Bound<'py, PyTuple>> {
    let (mut a_distances, mut a_indices) = (vec![T::from_f32(0.0); a.len()], vec![0i64; a.len()]);
    let (mut b_distances, mut b_indices) = (vec![T::from_f32(0.0); b.len()], vec![0i64; b.len()]);
    detached(py, || {
        crate::knn::chamfer(
            a,
            b,
            &mut a_distances,
            &mut a_indices,
            &mut b_distances,
            &mut b_indices,
        )
    })?;
    PyTuple::new(
        py,
        [
            a_distances.into_pyarray(py).into_any(),
            a_indices.into_pyarray(py).into_any(),
            b_distances.into_pyarray(py).into_any(),
            b_indices.into_pyarray(py).into_any(),
        ],
    )
}

/// chamfer(a (N, 3), b (M, 3), same dtype, N, M >= 1) -> (a_distances (N,), a_indices (N,),
/// b_distances (M,), b_indices (M,)): nearest neighbours of a in b and of b in a.
#[pyfunction]
fn chamfer<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    guarded(|| match (coordinates2("a", a)?, coordinates2("b", b)?) {
        (Coordinates2::F32(a), Coordinates2::F32(b)) => {
            chamfer_typed(py, triples("a", &a)?, triples("b", &b)?)
        }
        (Coordinates2::F64(a), Coordinates2::F64(b)) => {
            chamfer_typed(py, triples("a", &a)?, triples("b", &b)?)
        }
        _ => Err(PyTypeError::new_err(
            "a and b must have the same dtype (both float32 or both float64)",
        )),
    })
}

/// The rows of an array whose dims after the first are `trailing` (their product `N` numbers a
/// row), C-contiguous, or a ValueError naming `name` and the `layout` it must have.
fn rows<'a, const N: usize, T: Element, D: numpy::ndarray::Dimension>(
    name: &str,
    array: &'a numpy::PyReadonlyArray<'_, T, D>,
    trailing: &[usize],
    layout: &str,
) -> PyResult<&'a [[T; N]]> {
    debug_assert_eq!(trailing.iter().product::<usize>(), N);
    let shape = array.shape();
    array
        .as_slice()
        .ok()
        .filter(|_| shape.len() == trailing.len() + 1 && shape[1..] == *trailing)
        .map(|flat| flat.as_chunks::<N>().0)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "{name} must be a C-contiguous {layout} array, got shape {shape:?}"
            ))
        })
}

fn contiguous_slice<'a, T: Element>(
    name: &str,
    array: &'a numpy::PyReadonlyArray1<'_, T>,
) -> PyResult<&'a [T]> {
    array
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous 1-D array")))
}

fn box_frame(
    box_to_local: &PyReadonlyArray2<'_, f64>,
    half: &numpy::PyReadonlyArray1<'_, f64>,
) -> PyResult<crate::skinning::BoxFrame> {
    let box_shape = box_to_local.shape();
    let half = contiguous_slice("half", half)?;
    if box_shape != [3, 4] || half.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "box_to_local must be (3, 4) and half (3,), got {box_shape:?} and ({},)",
            half.len()
        )));
    }
    let b = box_to_local.as_array();
    if b.iter().chain(half).any(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(
            "box_to_local and half must be finite",
        ));
    }
    Ok(crate::skinning::BoxFrame {
        to_local: [0, 1, 2].map(|r| [b[[r, 0]], b[[r, 1]], b[[r, 2]], b[[r, 3]]]),
        half: [half[0], half[1], half[2]],
    })
}

fn topology<'a>(
    faces: &'a PyReadonlyArray2<'_, i64>,
    face_start: &'a numpy::PyReadonlyArray1<'_, i64>,
    vertex_faces: &'a numpy::PyReadonlyArray1<'_, i64>,
    edge_length: &'a numpy::PyReadonlyArray1<'_, f64>,
) -> PyResult<crate::skinning::Topology<'a>> {
    Ok(crate::skinning::Topology {
        faces: rows::<3, _, _>("faces", faces, &[3], "(F, 3) int64")?,
        face_start: contiguous_slice("face_start", face_start)?,
        vertex_faces: contiguous_slice("vertex_faces", vertex_faces)?,
        edge_length: contiguous_slice("edge_length", edge_length)?,
    })
}

fn triangles_array<'py>(py: Python<'py>, triangles: Vec<[[f64; 3]; 3]>) -> Bound<'py, PyAny> {
    let n = triangles.len();
    numpy::ndarray::Array3::from_shape_vec((n, 3, 3), triangles.into_flattened().into_flattened())
        .expect("n triangles of 3 corners fill an (n, 3, 3) array")
        .into_pyarray(py)
        .into_any()
}

/// skinned_box_contacts(rest (V, 3) f64, weight_start (V + 1,) i64, weight_bone (E,) i64,
/// weight (E,) f64, transforms (C, N, 3, 4) f64, joint_distance (C, J) f64, nearest_joint (V,)
/// i64, vertex_reach (V,) f64, patch_start (P + 1,) i64, patch_vertex (V,) i64, patch_sphere
/// (P, 4) f64, patch_bone_start (P + 1,) i64, patch_bone (Q,) i64, faces (F, 3) i64, face_start
/// (V + 1,) i64, vertex_faces (3F,) i64, edge_length (F,) f64, box_to_local (3, 4) f64, half
/// (3,) f64) ->
/// (deepest (C,) f64, triangle_frame (K,) i64, triangles (K, 3, 3) f64): per frame, the
/// deepest signed box distance of the vertices within reach, and where none is inside, the
/// triangles near the box that meet it (see rust/src/skinning.rs).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn skinned_box_contacts<'py>(
    py: Python<'py>,
    rest: PyReadonlyArray2<'py, f64>,
    weight_start: numpy::PyReadonlyArray1<'py, i64>,
    weight_bone: numpy::PyReadonlyArray1<'py, i64>,
    weight: numpy::PyReadonlyArray1<'py, f64>,
    transforms: numpy::PyReadonlyArray4<'py, f64>,
    joint_distance: PyReadonlyArray2<'py, f64>,
    nearest_joint: numpy::PyReadonlyArray1<'py, i64>,
    vertex_reach: numpy::PyReadonlyArray1<'py, f64>,
    patch_start: numpy::PyReadonlyArray1<'py, i64>,
    patch_vertex: numpy::PyReadonlyArray1<'py, i64>,
    patch_sphere: PyReadonlyArray2<'py, f64>,
    patch_bone_start: numpy::PyReadonlyArray1<'py, i64>,
    patch_bone: numpy::PyReadonlyArray1<'py, i64>,
    faces: PyReadonlyArray2<'py, i64>,
    face_start: numpy::PyReadonlyArray1<'py, i64>,
    vertex_faces: numpy::PyReadonlyArray1<'py, i64>,
    edge_length: numpy::PyReadonlyArray1<'py, f64>,
    box_to_local: PyReadonlyArray2<'py, f64>,
    half: numpy::PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyTuple>> {
    use crate::skinning::{Patches, Reach, SparseWeights};
    guarded(|| {
        let rest = triples("rest", &rest)?;
        let bones = transforms.shape()[1];
        let transforms =
            rows::<12, _, _>("transforms", &transforms, &[bones, 3, 4], "(C, N, 3, 4)")?;
        let joints = joint_distance.shape()[1];
        let joint_distance = joint_distance.as_slice().map_err(|_| {
            PyValueError::new_err("joint_distance must be a C-contiguous (C, J) array")
        })?;
        let box_frame = box_frame(&box_to_local, &half)?;
        let topology = topology(&faces, &face_start, &vertex_faces, &edge_length)?;
        let weights = SparseWeights {
            start: contiguous_slice("weight_start", &weight_start)?,
            bones: contiguous_slice("weight_bone", &weight_bone)?,
            weights: contiguous_slice("weight", &weight)?,
        };
        let reach = Reach {
            joint_distance,
            joints,
            nearest_joint: contiguous_slice("nearest_joint", &nearest_joint)?,
            vertex_reach: contiguous_slice("vertex_reach", &vertex_reach)?,
        };
        let patches = Patches {
            start: contiguous_slice("patch_start", &patch_start)?,
            vertex: contiguous_slice("patch_vertex", &patch_vertex)?,
            sphere: rows::<4, _, _>("patch_sphere", &patch_sphere, &[4], "(P, 4) float64")?,
            bone_start: contiguous_slice("patch_bone_start", &patch_bone_start)?,
            bone: contiguous_slice("patch_bone", &patch_bone)?,
        };
        let contacts = detached(py, || {
            crate::skinning::skinned_box_contacts(
                rest, &weights, transforms, bones, &reach, &patches, &topology, &box_frame,
            )
        })?;
        PyTuple::new(
            py,
            [
                contacts.deepest.into_pyarray(py).into_any(),
                contacts.triangle_frame.into_pyarray(py).into_any(),
                triangles_array(py, contacts.triangles),
            ],
        )
    })
}

/// posed_box_contacts(vertex_ids (M,) i64, vertices (M, 3) f64, faces (F, 3) i64, face_start
/// (V + 1,) i64, vertex_faces (3F,) i64, edge_length (F,) f64, box_to_local (3, 4) f64, half
/// (3,) f64) -> (deepest float, triangles (K, 3, 3) f64): one frame posed outside
/// the core (models with pose correctives), as one frame of skinned_box_contacts.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn posed_box_contacts<'py>(
    py: Python<'py>,
    vertex_ids: numpy::PyReadonlyArray1<'py, i64>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: PyReadonlyArray2<'py, i64>,
    face_start: numpy::PyReadonlyArray1<'py, i64>,
    vertex_faces: numpy::PyReadonlyArray1<'py, i64>,
    edge_length: numpy::PyReadonlyArray1<'py, f64>,
    box_to_local: PyReadonlyArray2<'py, f64>,
    half: numpy::PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyTuple>> {
    guarded(|| {
        let vertex_ids = contiguous_slice("vertex_ids", &vertex_ids)?;
        let vertices = triples("vertices", &vertices)?;
        let box_frame = box_frame(&box_to_local, &half)?;
        let topology = topology(&faces, &face_start, &vertex_faces, &edge_length)?;
        let (deepest, triangles) = detached(py, || {
            crate::skinning::posed_box_contacts(vertex_ids, vertices, &topology, &box_frame)
        })?;
        PyTuple::new(
            py,
            [
                deepest.into_pyobject(py)?.into_any(),
                triangles_array(py, triangles),
            ],
        )
    })
}

/// bone_transforms(rotations (C, S, 3, 3) f64, slot_of_bone (N,) i64, order (N,) i64, parent
/// (N,) i64, offsets (N, 3) f64, heads (N, 3) f64, rotation_offsets (N, 3, 3) f64, root (C, 3)
/// f64) -> (C, N, 3, 4) f64: every bone's skinning transform [R | t] per frame, down the tree
/// in `order` (see rust/src/skinning.rs), as ShapedBody.bone_transforms.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn bone_transforms<'py>(
    py: Python<'py>,
    rotations: numpy::PyReadonlyArray4<'py, f64>,
    slot_of_bone: numpy::PyReadonlyArray1<'py, i64>,
    order: numpy::PyReadonlyArray1<'py, i64>,
    parent: numpy::PyReadonlyArray1<'py, i64>,
    offsets: PyReadonlyArray2<'py, f64>,
    heads: PyReadonlyArray2<'py, f64>,
    rotation_offsets: PyReadonlyArray3<'py, f64>,
    root: PyReadonlyArray2<'py, f64>,
) -> PyResult<Bound<'py, PyAny>> {
    guarded(|| {
        let slots = rotations.shape()[1];
        let rotation_rows =
            rows::<9, _, _>("rotations", &rotations, &[slots, 3, 3], "(C, S, 3, 3)")?;
        let tree = crate::skinning::BoneTree {
            order: contiguous_slice("order", &order)?,
            parent: contiguous_slice("parent", &parent)?,
            slot: contiguous_slice("slot_of_bone", &slot_of_bone)?,
            offset: triples("offsets", &offsets)?,
            head: triples("heads", &heads)?,
            rotation_offset: rows::<9, _, _>(
                "rotation_offsets",
                &rotation_offsets,
                &[3, 3],
                "(N, 3, 3)",
            )?,
        };
        let root = triples("root", &root)?;
        // (the frames of root: the core refuses rotations of any other count)
        let (frames, bones) = (root.len(), tree.order.len());
        let transforms = detached(py, || {
            crate::skinning::bone_transforms(rotation_rows, slots, &tree, root)
        })?;
        let values: Vec<f64> = transforms.into_flattened();
        Ok(
            numpy::ndarray::Array4::from_shape_vec((frames, bones, 3, 4), values)
                .expect("C frames of N transforms fill a (C, N, 3, 4) array")
                .into_pyarray(py)
                .into_any(),
        )
    })
}

/// object_points_in_hand(vertices (B T, V, 3) f32, at_surface (B T, V) bool, faces (F, 3) i64,
/// motions: B tuples (point_start (T + 1,) i64, points (n,) i64, reference_start (T + 1,) i64,
/// references (r,) i64, object_points (P, 3) f32), tolerance, thickness) -> (frame, point,
/// vertex) (K,) i64 each: the candidate object points inside each frame's hand (frame within
/// B T, point a row of its motion's object points) and their nearest vertex (rust/src/hand.rs).
#[pyfunction]
fn object_points_in_hand<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray3<'py, f32>,
    at_surface: PyReadonlyArray2<'py, bool>,
    faces: PyReadonlyArray2<'py, i64>,
    motions: Vec<MotionCandidates<'py>>,
    tolerance: f32,
    thickness: f32,
) -> PyResult<Bound<'py, PyTuple>> {
    use crate::hand::{FrameCandidates, PosedHands};
    guarded(|| {
        let vertex_count = vertices.shape()[1];
        let hands = PosedHands {
            vertices: hand_vertex_rows(&vertices)?,
            vertex_count,
            at_surface: frame_flags("at_surface", &at_surface, &vertices)?,
            faces: rows::<3, _, _>("faces", &faces, &[3], "(F, 3) int64")?,
        };
        let candidates = motions
            .iter()
            .map(
                |(point_start, points, reference_start, references, object_points)| {
                    Ok(FrameCandidates {
                        point_start: contiguous_slice("point_start", point_start)?,
                        points: contiguous_slice("points", points)?,
                        reference_start: contiguous_slice("reference_start", reference_start)?,
                        references: contiguous_slice("references", references)?,
                        object_points: rows::<3, _, _>(
                            "object_points",
                            object_points,
                            &[3],
                            "(P, 3) float32",
                        )?,
                    })
                },
            )
            .collect::<PyResult<Vec<_>>>()?;
        let found = detached(py, || {
            crate::hand::object_points_in_hand(&hands, &candidates, tolerance, thickness)
        })?;
        PyTuple::new(
            py,
            [
                found.frame.into_pyarray(py).into_any(),
                found.point.into_pyarray(py).into_any(),
                found.vertex.into_pyarray(py).into_any(),
            ],
        )
    })
}

/// One motion's candidates as Python passes them to object_points_in_hand.
type MotionCandidates<'py> = (
    numpy::PyReadonlyArray1<'py, i64>,
    numpy::PyReadonlyArray1<'py, i64>,
    numpy::PyReadonlyArray1<'py, i64>,
    numpy::PyReadonlyArray1<'py, i64>,
    PyReadonlyArray2<'py, f32>,
);

/// hand_candidates(vertices (T, V, 3) f32, at_surface (T, V) bool, near_box (T, V) bool, frames
/// (k,) i64, object_points (P, 3) f32, tolerance, thickness, margin) -> (point_start (k + 1,),
/// points, reference_start (k + 1,), references) i64: the requested frames' candidates of
/// object_points_in_hand that stay valid while no vertex moves farther than `margin`
/// (rust/src/hand.rs).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn hand_candidates<'py>(
    py: Python<'py>,
    vertices: PyReadonlyArray3<'py, f32>,
    at_surface: PyReadonlyArray2<'py, bool>,
    near_box: PyReadonlyArray2<'py, bool>,
    frames: numpy::PyReadonlyArray1<'py, i64>,
    object_points: PyReadonlyArray2<'py, f32>,
    tolerance: f32,
    thickness: f32,
    margin: f32,
) -> PyResult<Bound<'py, PyTuple>> {
    use crate::hand::PosedHands;
    guarded(|| {
        let hands = PosedHands {
            vertices: hand_vertex_rows(&vertices)?,
            vertex_count: vertices.shape()[1],
            at_surface: frame_flags("at_surface", &at_surface, &vertices)?,
            faces: &[],
        };
        let near_box = frame_flags("near_box", &near_box, &vertices)?;
        let frames = contiguous_slice("frames", &frames)?;
        let object_points =
            rows::<3, _, _>("object_points", &object_points, &[3], "(P, 3) float32")?;
        let found = detached(py, || {
            crate::hand::hand_candidates(
                &hands,
                near_box,
                frames,
                object_points,
                tolerance,
                thickness,
                margin,
            )
        })?;
        PyTuple::new(
            py,
            [
                found.point_start.into_pyarray(py).into_any(),
                found.points.into_pyarray(py).into_any(),
                found.reference_start.into_pyarray(py).into_any(),
                found.references.into_pyarray(py).into_any(),
            ],
        )
    })
}

/// The (T, V, 3) float32 hand vertices as xyz rows.
fn hand_vertex_rows<'a>(vertices: &'a PyReadonlyArray3<'_, f32>) -> PyResult<&'a [[f32; 3]]> {
    vertices
        .as_slice()
        .ok()
        .filter(|_| vertices.shape()[2] == 3)
        .map(|flat| flat.as_chunks::<3>().0)
        .ok_or_else(|| {
            PyValueError::new_err("vertices must be a C-contiguous (T, V, 3) float32 array")
        })
}

/// (T, V) bool flags of the frames of (T, V, 3) `vertices`.
fn frame_flags<'a>(
    name: &str,
    flags: &'a PyReadonlyArray2<'_, bool>,
    vertices: &PyReadonlyArray3<'_, f32>,
) -> PyResult<&'a [bool]> {
    flags
        .as_slice()
        .ok()
        .filter(|_| flags.shape() == &vertices.shape()[..2])
        .ok_or_else(|| {
            PyValueError::new_err(format!("{name} must be a C-contiguous (T, V) bool array"))
        })
}

fn add_geometry(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyMesh>()?;
    m.add_function(wrap_pyfunction!(intersection_volume, m)?)?;
    m.add_function(wrap_pyfunction!(intersection_volumes, m)?)?;
    m.add_function(wrap_pyfunction!(nearest_neighbors, m)?)?;
    m.add_function(wrap_pyfunction!(chamfer, m)?)?;
    m.add_function(wrap_pyfunction!(skinned_box_contacts, m)?)?;
    m.add_function(wrap_pyfunction!(posed_box_contacts, m)?)?;
    m.add_function(wrap_pyfunction!(bone_transforms, m)?)?;
    m.add_function(wrap_pyfunction!(object_points_in_hand, m)?)?;
    m.add_function(wrap_pyfunction!(hand_candidates, m)?)?;
    Ok(())
}
// --------------------------------------------------------------------- end of geometry core --

// ---------------------------------------------------------------------------------------------
// Two-bone IK (rust/src/ik.rs). Owned by the IK work; the Python wrapper
// (pykin_grasp/geometry/ik.py) checks shapes/dtypes and makes the arrays C-contiguous first.
// ---------------------------------------------------------------------------------------------

fn ik_slice<'a, T: numpy::Element>(
    name: &str,
    array: &'a numpy::PyReadonlyArray2<'_, T>,
) -> PyResult<&'a [T]> {
    // `triples` checks the shape and C order: `as_slice` alone would also accept a
    // Fortran-ordered array and read its columns as rows.
    Ok(triples(name, array)?.as_flattened())
}

/// The five output arrays of one call, either fresh or the caller's (`out=`).
struct IkOutputs<'py, T: numpy::Element> {
    mid: numpy::PyReadwriteArray2<'py, T>,
    end: numpy::PyReadwriteArray2<'py, T>,
    root_rotation: numpy::PyReadwriteArray3<'py, T>,
    mid_rotation: numpy::PyReadwriteArray3<'py, T>,
    reached: numpy::PyReadwriteArray1<'py, bool>,
}

/// Extraction fails on a wrong dtype or rank, a read-only array, or one that overlaps an input
/// (the numpy crate tracks the inputs' read borrows).
fn ik_output_error(name: &str) -> PyErr {
    PyValueError::new_err(format!(
        "out.{name} must be a writeable array of the inputs' dtype (bool for reached), not sharing memory with any input or other output"
    ))
}

fn ik_output_slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    name: &str,
    array: &'a mut numpy::PyReadwriteArray<'_, T, D>,
) -> PyResult<&'a mut [T]> {
    if !array.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "out.{name} must be C-contiguous"
        )));
    }
    array.as_slice_mut().map_err(|_| {
        PyValueError::new_err(format!("out.{name} must be an aligned, C-contiguous array"))
    })
}

/// The bytes `[start, end)` a slice covers.
fn slice_range<T>(values: &[T]) -> (usize, usize) {
    let start = values.as_ptr() as usize;
    (start, start + std::mem::size_of_val(values))
}

/// The bytes `[start, end)` an output array covers, read from its raw data pointer (no
/// reference to its contents is made); it must be C-contiguous for that to be the whole of it.
fn output_range<T: numpy::Element, D: numpy::ndarray::Dimension>(
    name: &str,
    array: &numpy::PyReadwriteArray<'_, T, D>,
) -> PyResult<(usize, usize)> {
    use numpy::PyArrayMethods;
    if !array.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "out.{name} must be C-contiguous"
        )));
    }
    let start = array.data() as usize;
    Ok((start, start + array.len() * std::mem::size_of::<T>()))
}

/// Whether two byte ranges share a byte (empty ranges share none).
fn overlaps(a: (usize, usize), b: (usize, usize)) -> bool {
    a.0 < b.1 && b.0 < a.1 && a.0 < a.1 && b.0 < b.1
}

/// Maps every page of a fresh output buffer up front, with one madvise(MADV_POPULATE_WRITE):
/// the kernel zero-fills them in one pass (~6 ms for the ~100 MB of 1e6 chains here) instead of
/// both solver threads taking, and contending on, page faults as they first write them (which
/// made the fresh-output solve ~3x slower than writing into reused arrays). Harmless where the
/// kernel lacks it (before Linux 5.14): the pages then fault in as before.
fn populate_for_writing<T>(values: &mut [T]) {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sysconf has no preconditions.
        let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(1) as usize;
        let start = values.as_mut_ptr() as usize;
        let end = start + std::mem::size_of_val(values);
        let (first, last) = (start.next_multiple_of(page), end / page * page);
        if last > first {
            // SAFETY: the whole pages [first, last) lie inside `values`, which is borrowed
            // mutably; MADV_POPULATE_WRITE maps them without changing their contents.
            unsafe {
                libc::madvise(
                    first as *mut libc::c_void,
                    last - first,
                    libc::MADV_POPULATE_WRITE,
                )
            };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = values;
}

fn two_bone_ik_typed<'py, T>(
    py: Python<'py>,
    root: &Bound<'py, PyAny>,
    mid: &Bound<'py, PyAny>,
    end: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    pole: Option<&Bound<'py, PyAny>>,
    out: Option<&Bound<'py, pyo3::types::PyTuple>>,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>>
where
    T: numpy::Element + crate::ik::IkScalar,
{
    use numpy::{PyArray1, PyArray2, PyArray3, PyReadonlyArray2};
    let read = |name: &str, value: &Bound<'py, PyAny>| -> PyResult<PyReadonlyArray2<'py, T>> {
        value.extract::<PyReadonlyArray2<'py, T>>().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "{name} must be an (N, 3) array of the same float dtype as root"
            ))
        })
    };
    let (root, mid, end, target) = (
        read("root", root)?,
        read("mid", mid)?,
        read("end", end)?,
        read("target", target)?,
    );
    let pole = pole.map(|p| read("pole", p)).transpose()?;
    let n = root.as_array().nrows();
    let arrays: [Bound<'py, PyAny>; 5] = match out {
        Some(given) => {
            if given.len() != 5 {
                return Err(PyValueError::new_err(
                    "out must be (mid, end, root_rotation, mid_rotation, reached)",
                ));
            }
            [
                given.get_item(0)?,
                given.get_item(1)?,
                given.get_item(2)?,
                given.get_item(3)?,
                given.get_item(4)?,
            ]
        }
        // Zeroed numpy buffers (not Rust Vecs): numpy asks the kernel for huge pages on large
        // arrays, which makes the page faults on the ~100 MB of output of 1e6 chains cheaper;
        // they are mapped before the solve (`populate_for_writing`).
        None => [
            PyArray2::<T>::zeros(py, [n, 3], false).into_any(),
            PyArray2::<T>::zeros(py, [n, 3], false).into_any(),
            PyArray3::<T>::zeros(py, [n, 3, 3], false).into_any(),
            PyArray3::<T>::zeros(py, [n, 3, 3], false).into_any(),
            PyArray1::<bool>::zeros(py, [n], false).into_any(),
        ],
    };
    let mut writes = IkOutputs {
        mid: arrays[0].extract().map_err(|_| ik_output_error("mid"))?,
        end: arrays[1].extract().map_err(|_| ik_output_error("end"))?,
        root_rotation: arrays[2]
            .extract()
            .map_err(|_| ik_output_error("root_rotation"))?,
        mid_rotation: arrays[3]
            .extract()
            .map_err(|_| ik_output_error("mid_rotation"))?,
        reached: arrays[4]
            .extract()
            .map_err(|_| ik_output_error("reached"))?,
    };
    {
        let chains = crate::ik::Chains {
            root: ik_slice("root", &root)?,
            mid: ik_slice("mid", &mid)?,
            end: ik_slice("end", &end)?,
            target: ik_slice("target", &target)?,
            pole: pole.as_ref().map(|p| ik_slice("pole", p)).transpose()?,
        };
        // Outputs must not share a byte with an input or with each other: Rust would otherwise
        // hold `&[T]` and `&mut [T]` over the same memory. numpy's borrow tracking misses
        // overlaps between arrays of different bases (two `np.frombuffer` views of one buffer,
        // `tensor.numpy()` called twice), so compare the raw address ranges, before any
        // `&mut` exists.
        let mut inputs: Vec<(&str, (usize, usize))> = vec![
            ("root", slice_range(chains.root)),
            ("mid", slice_range(chains.mid)),
            ("end", slice_range(chains.end)),
            ("target", slice_range(chains.target)),
        ];
        if let Some(pole) = chains.pole {
            inputs.push(("pole", slice_range(pole)));
        }
        let outputs = [
            ("mid", output_range("mid", &writes.mid)?),
            ("end", output_range("end", &writes.end)?),
            (
                "root_rotation",
                output_range("root_rotation", &writes.root_rotation)?,
            ),
            (
                "mid_rotation",
                output_range("mid_rotation", &writes.mid_rotation)?,
            ),
            ("reached", output_range("reached", &writes.reached)?),
        ];
        for (k, &(name, range)) in outputs.iter().enumerate() {
            if let Some((input, _)) = inputs.iter().find(|(_, other)| overlaps(range, *other)) {
                return Err(PyValueError::new_err(format!(
                    "out.{name} shares memory with the input {input}; the outputs must be separate arrays"
                )));
            }
            if let Some((other, _)) = outputs[..k]
                .iter()
                .find(|(_, other)| overlaps(range, *other))
            {
                return Err(PyValueError::new_err(format!(
                    "out.{other} and out.{name} share memory; the outputs must be separate arrays"
                )));
            }
        }
        // The lengths (and so the shapes, given C order) are checked by `two_bone_ik_into`.
        let solution = crate::ik::SolutionMut {
            mid: ik_output_slice("mid", &mut writes.mid)?,
            end: ik_output_slice("end", &mut writes.end)?,
            root_rotation: ik_output_slice("root_rotation", &mut writes.root_rotation)?,
            mid_rotation: ik_output_slice("mid_rotation", &mut writes.mid_rotation)?,
            reached: ik_output_slice("reached", &mut writes.reached)?,
        };
        let fresh = out.is_none();
        py.detach(|| {
            if fresh {
                populate_for_writing(solution.root_rotation);
                populate_for_writing(solution.mid_rotation);
                populate_for_writing(solution.mid);
                populate_for_writing(solution.end);
            }
            crate::ik::two_bone_ik_into(chains, solution)
        })
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?;
    }
    drop(writes);
    PyTuple::new(py, arrays)
}

/// two_bone_ik(root, mid, end, target, pole=None, out=None) -> (mid, end, root_rotation, mid_rotation, reached)
///
/// All inputs (N, 3) C-contiguous, all float32 or all float64; outputs in the same dtype,
/// written into `out` = (mid, end, root_rotation, mid_rotation, reached) when given (returned).
#[pyfunction]
#[pyo3(signature = (root, mid, end, target, pole=None, out=None))]
fn two_bone_ik<'py>(
    py: Python<'py>,
    root: &Bound<'py, PyAny>,
    mid: &Bound<'py, PyAny>,
    end: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    pole: Option<&Bound<'py, PyAny>>,
    out: Option<&Bound<'py, pyo3::types::PyTuple>>,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
    guarded(|| {
        if root.extract::<numpy::PyReadonlyArray2<'py, f32>>().is_ok() {
            two_bone_ik_typed::<f32>(py, root, mid, end, target, pole, out)
        } else {
            two_bone_ik_typed::<f64>(py, root, mid, end, target, pole, out)
        }
    })
}
// ------------------------------------------------------------------------ end of two-bone IK --

/// _panic_through_guard(detach: bool): panics on purpose, inside the GIL-free part when
/// `detach`, to let the tests check that [`guarded`] turns a panic into a `RuntimeError`.
#[pyfunction]
fn _panic_through_guard(py: Python<'_>, detach: bool) -> PyResult<()> {
    guarded(|| {
        if detach {
            detached(py, || -> GeometryResult<()> {
                panic!("deliberate panic (GIL released)")
            })
        } else {
            panic!("deliberate panic (GIL held)")
        }
    })
}

// gil_used = true: see the module notes (inputs are read in place and must not change during
// a call).
#[pymodule(gil_used = true)]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    add_geometry(m)?;
    m.add_function(wrap_pyfunction!(two_bone_ik, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_through_guard, m)?)?;
    Ok(())
}
