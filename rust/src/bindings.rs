//! The Python bindings: argument checks, zero-copy input, GIL release, error mapping.
//! Nothing here computes geometry; it calls the pure-Rust modules of this crate.

use pyo3::prelude::*;

// ---------------------------------------------------------------------------------------------
// Two-bone IK (rust/src/ik.rs). Owned by the IK work; the Python wrapper
// (pykin_grasp/geometry/ik.py) checks shapes/dtypes and makes the arrays C-contiguous first.
// ---------------------------------------------------------------------------------------------

fn ik_slice<'a, T: numpy::Element>(
    name: &str,
    array: &'a numpy::PyReadonlyArray2<'_, T>,
) -> PyResult<&'a [T]> {
    array.as_slice().map_err(|_| {
        pyo3::exceptions::PyValueError::new_err(format!("{name} must be a C-contiguous (N, 3) array"))
    })
}

fn two_bone_ik_typed<'py, T>(
    py: Python<'py>,
    root: &Bound<'py, PyAny>,
    mid: &Bound<'py, PyAny>,
    end: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    pole: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>>
where
    T: numpy::Element + crate::ik::IkScalar,
{
    use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2};
    let read = |name: &str, value: &Bound<'py, PyAny>| -> PyResult<PyReadonlyArray2<'py, T>> {
        value.extract::<PyReadonlyArray2<'py, T>>().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "{name} must be an (N, 3) array of the same float dtype as root"
            ))
        })
    };
    let (root, mid, end, target) =
        (read("root", root)?, read("mid", mid)?, read("end", end)?, read("target", target)?);
    let pole = pole.map(|p| read("pole", p)).transpose()?;
    let n = root.as_array().nrows();
    // Zeroed numpy buffers (not Rust Vecs): numpy asks the kernel for huge pages on large
    // arrays, which makes first-touch page faults on the ~100 MB of output of 1e6 chains cheap.
    let new_mid = PyArray2::<T>::zeros(py, [n, 3], false);
    let new_end = PyArray2::<T>::zeros(py, [n, 3], false);
    let root_rotation = PyArray3::<T>::zeros(py, [n, 3, 3], false);
    let mid_rotation = PyArray3::<T>::zeros(py, [n, 3, 3], false);
    let reached = PyArray1::<bool>::zeros(py, [n], false);
    {
        let chains = crate::ik::Chains {
            root: ik_slice("root", &root)?,
            mid: ik_slice("mid", &mid)?,
            end: ik_slice("end", &end)?,
            target: ik_slice("target", &target)?,
            pole: pole.as_ref().map(|p| ik_slice("pole", p)).transpose()?,
        };
        // SAFETY: the output arrays were created just above and are not shared yet.
        let out = unsafe {
            crate::ik::SolutionMut {
                mid: new_mid.as_slice_mut()?,
                end: new_end.as_slice_mut()?,
                root_rotation: root_rotation.as_slice_mut()?,
                mid_rotation: mid_rotation.as_slice_mut()?,
                reached: reached.as_slice_mut()?,
            }
        };
        py.detach(|| crate::ik::two_bone_ik_into(chains, out))
            .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?;
    }
    pyo3::types::PyTuple::new(
        py,
        [new_mid.into_any(), new_end.into_any(), root_rotation.into_any(), mid_rotation.into_any(), reached.into_any()],
    )
}

/// two_bone_ik(root, mid, end, target, pole=None) -> (mid, end, root_rotation, mid_rotation, reached)
///
/// All inputs (N, 3) C-contiguous, all float32 or all float64; outputs in the same dtype.
#[pyfunction]
#[pyo3(signature = (root, mid, end, target, pole=None))]
fn two_bone_ik<'py>(
    py: Python<'py>,
    root: &Bound<'py, PyAny>,
    mid: &Bound<'py, PyAny>,
    end: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    pole: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
    if root.extract::<numpy::PyReadonlyArray2<'py, f32>>().is_ok() {
        two_bone_ik_typed::<f32>(py, root, mid, end, target, pole)
    } else {
        two_bone_ik_typed::<f64>(py, root, mid, end, target, pole)
    }
}
// ------------------------------------------------------------------------ end of two-bone IK --

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(two_bone_ik, m)?)?;
    Ok(())
}
