//! Argument conversion: Python objects to the core's types, every bad value a `TypeError` or
//! `ValueError` that names the argument (and the element of an array).

use std::collections::hash_map::RandomState;
use std::hash::{BuildHasher, Hasher};

use numpy::{PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use shoal_core::World as CoreWorld;
use shoal_core::control::ControllerKind;

/// A non-negative int argument (bools and floats refused) at most `max`.
pub(crate) fn int_arg(obj: &Bound<'_, PyAny>, name: &str, max: u64) -> PyResult<u64> {
    let tname = || {
        obj.get_type()
            .name()
            .map_or_else(|_| "?".into(), |n| n.to_string())
    };
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int, got bool"
        )));
    }
    let index = obj
        .py()
        .import("operator")?
        .call_method1("index", (obj,))
        .map_err(|_| PyTypeError::new_err(format!("{name} must be an int, got {}", tname())))?;
    let v: i128 = index.extract().map_err(|_| {
        PyValueError::new_err(format!("{name} must be within [0, {max}], got {index}"))
    })?;
    u64::try_from(v)
        .ok()
        .filter(|&x| x <= max)
        .ok_or_else(|| PyValueError::new_err(format!("{name} must be within [0, {max}], got {v}")))
}

pub(crate) fn usize_arg(obj: &Bound<'_, PyAny>, name: &str, max: usize) -> PyResult<usize> {
    Ok(int_arg(obj, name, max as u64)? as usize)
}

/// A list of distinct non-negative ints below `bound` (an int alone is refused: a list is
/// expected). At most `bound` items are read: more, or a repeated index, is a `ValueError`
/// naming the argument, so one call's work is bounded by the batch.
pub(crate) fn index_list(obj: &Bound<'_, PyAny>, name: &str, bound: usize) -> PyResult<Vec<usize>> {
    if obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__index__")? {
        return Err(PyTypeError::new_err(format!(
            "{name} must be a sequence of ints"
        )));
    }
    let too_many = || {
        PyValueError::new_err(format!(
            "{name}: more than {bound} indices (there are {bound}; each may appear once)"
        ))
    };
    if obj.len().is_ok_and(|n| n > bound) {
        return Err(too_many());
    }
    let iter = obj
        .try_iter()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a sequence of ints")))?;
    // `bound` is a batch's env or vehicle count, itself bounded (MAX_VEHICLE_SLOTS).
    let mut seen = vec![false; bound];
    let mut out = Vec::new();
    for (i, x) in iter.enumerate() {
        if i >= bound {
            return Err(too_many());
        }
        let v = usize_arg(&x?, &format!("{name}[{i}]"), usize::MAX)?;
        if v >= bound {
            return Err(PyValueError::new_err(format!(
                "{name}[{i}] = {v} out of range (must be < {bound})"
            )));
        }
        if std::mem::replace(&mut seen[v], true) {
            return Err(PyValueError::new_err(format!(
                "{name}[{i}] = {v} appears more than once (each index may appear once)"
            )));
        }
        out.push(v);
    }
    Ok(out)
}

pub(crate) fn entropy_seed() -> u64 {
    RandomState::new().build_hasher().finish()
}

/// A seed's 32-bit words, least significant first (any non-negative Python int, as NumPy).
pub(crate) fn seed_words(obj: &Bound<'_, PyAny>) -> PyResult<Vec<u32>> {
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(PyTypeError::new_err("seed must be an int, got bool"));
    }
    let tname = obj
        .get_type()
        .name()
        .map_or_else(|_| "?".into(), |n| n.to_string());
    let int = obj
        .py()
        .import("operator")?
        .call_method1("index", (obj,))
        .map_err(|_| {
            PyTypeError::new_err(format!(
                "seed must be an int, a sequence of ints or None, got {tname}"
            ))
        })?;
    if int.lt(0)? {
        return Err(PyValueError::new_err(format!(
            "seed must be a non-negative int, got {int}"
        )));
    }
    let bits: usize = int.call_method0("bit_length")?.extract()?;
    if bits > 1 << 16 {
        return Err(PyValueError::new_err(format!(
            "seed has {bits} bits, more than the limit of 65536"
        )));
    }
    let nbytes = bits.div_ceil(32).max(1) * 4;
    let bytes: Vec<u8> = int
        .call_method1("to_bytes", (nbytes, "little"))?
        .extract()?;
    Ok(bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

/// Per-env stream keys: an int seed s gives env e the key of (s, e); a sequence gives env e the
/// key of (seed[e], 0); None fresh entropy (docs/robustness.md).
pub(crate) fn seed_list(seed: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Vec<u64>> {
    use shoal_core::rng::env_key;
    let Some(seed) = seed.filter(|s| !s.is_none()) else {
        let words = {
            let e = entropy_seed();
            [e as u32, (e >> 32) as u32, entropy_seed() as u32]
        };
        return Ok((0..n as u64).map(|e| env_key(&words, e)).collect());
    };
    if seed.hasattr("__index__")? || seed.is_instance_of::<pyo3::types::PyBool>() {
        let words = seed_words(seed)?;
        return Ok((0..n as u64).map(|e| env_key(&words, e)).collect());
    }
    if seed.is_instance_of::<pyo3::types::PyString>() || refuse_masked(seed, "seed").is_err() {
        return Err(PyTypeError::new_err(
            "seed must be an int, a sequence of ints or None",
        ));
    }
    let Ok(iter) = seed.try_iter() else {
        let tname = seed
            .get_type()
            .name()
            .map_or_else(|_| "?".into(), |n| n.to_string());
        return Err(PyTypeError::new_err(format!(
            "seed must be an int, a sequence of ints or None, got {tname}"
        )));
    };
    let list: Vec<Bound<'_, PyAny>> = iter.collect::<PyResult<_>>()?;
    if list.len() != n {
        return Err(PyValueError::new_err(format!(
            "seed: expected {n} seeds (one per env), got {}",
            list.len()
        )));
    }
    list.iter()
        .map(|s| Ok(env_key(&seed_words(s)?, 0)))
        .collect()
}

/// Masked arrays are refused: their hidden data would be used as if it were valid.
pub(crate) fn refuse_masked(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<()> {
    let py = obj.py();
    if let Ok(ma) = py.import("numpy.ma") {
        if obj.is_instance(&ma.getattr("MaskedArray")?)? {
            return Err(PyTypeError::new_err(format!(
                "{name} must be a plain numpy.ndarray, not a masked array (fill it first: \
                 numpy.ma.filled(a, value))"
            )));
        }
    }
    Ok(())
}

/// Read a float array of the given shape in logical (C) order, whatever its memory layout.
pub(crate) fn read_f64_array(
    obj: &Bound<'_, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<Vec<f64>> {
    refuse_masked(obj, name)?;
    let Ok(arr) = obj.cast::<PyUntypedArray>() else {
        let tname = obj
            .get_type()
            .name()
            .map_or_else(|_| "?".into(), |n| n.to_string());
        return Err(PyTypeError::new_err(format!(
            "{name} must be a numpy.ndarray of float32 or float64, got {tname}"
        )));
    };
    if arr.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape {shape:?}, got {:?}",
            arr.shape()
        )));
    }
    let dtype = arr.dtype();
    let py = obj.py();
    if dtype.is_equiv_to(&numpy::dtype::<f64>(py)) {
        let a = obj.cast::<numpy::PyArrayDyn<f64>>()?.readonly();
        if let Ok(s) = a.as_slice() {
            if a.is_c_contiguous() {
                return Ok(s.to_vec());
            }
        }
        return Ok(a.as_array().iter().copied().collect());
    }
    if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        let a = obj.cast::<numpy::PyArrayDyn<f32>>()?.readonly();
        return Ok(a.as_array().iter().map(|&x| f64::from(x)).collect());
    }
    Err(PyTypeError::new_err(format!(
        "{name} must have dtype float32 or float64, got {}",
        dtype.str().map_or_else(|_| "?".into(), |s| s.to_string())
    )))
}

pub(crate) fn parse_kind(kind: &str) -> PyResult<ControllerKind> {
    ControllerKind::parse(kind).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown controller {kind:?}: expected one of adaptive_smc, adaptive_smc_mpc, \
             traditional_smc, pid, external"
        ))
    })
}

pub(crate) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "?".into(), |n| n.to_string())
}

pub(crate) fn vehicle_index(w: &CoreWorld, vehicle: &Bound<'_, PyAny>) -> PyResult<usize> {
    let names = vehicle_names(w);
    if let Ok(name) = vehicle.extract::<String>() {
        return names.iter().position(|n| *n == name).ok_or_else(|| {
            PyValueError::new_err(format!("unknown vehicle {name:?}: vehicles are {names:?}"))
        });
    }
    if vehicle.is_instance_of::<pyo3::types::PyBool>() || !vehicle.hasattr("__index__")? {
        return Err(PyTypeError::new_err(format!(
            "vehicle must be a name or an index, got {}",
            type_name(vehicle)
        )));
    }
    let i = usize_arg(vehicle, "vehicle", usize::MAX)?;
    if i >= names.len() {
        return Err(PyValueError::new_err(format!(
            "vehicle index {i} out of range (num_vehicles = {})",
            names.len()
        )));
    }
    Ok(i)
}

pub(crate) fn vehicle_names(w: &CoreWorld) -> Vec<String> {
    w.scenario()
        .config
        .vehicles
        .iter()
        .map(|v| v.name.clone())
        .collect()
}

pub(crate) fn check_env(w: &CoreWorld, env: usize) -> PyResult<()> {
    if env >= w.num_envs() {
        return Err(PyValueError::new_err(format!(
            "env index {env} out of range (num_envs = {})",
            w.num_envs()
        )));
    }
    Ok(())
}

pub(crate) fn env_arg(w: &CoreWorld, env: &Bound<'_, PyAny>) -> PyResult<usize> {
    let e = usize_arg(env, "env", usize::MAX)?;
    check_env(w, e)?;
    Ok(e)
}

pub(crate) fn finite_times(t: &numpy::ndarray::ArrayView1<'_, f64>, what: &str) -> PyResult<()> {
    if t.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("{what} must be finite")));
    }
    Ok(())
}
