//! The field reader of gridded flows: a Python callable (the package registers
//! `shoal.currents.read_field`, built on xarray) behind the core's `FieldReader`.

use std::path::PathBuf;

use numpy::{PyReadonlyArray1, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shoal_core::error::ScenarioError as CoreScenarioError;
use shoal_core::grid::{FieldReader, FieldRequest, RawField};

struct PyReader {
    func: Py<PyAny>,
    data_dir: Option<PathBuf>,
}

fn invalid(file: &std::path::Path, msg: impl std::fmt::Display) -> CoreScenarioError {
    CoreScenarioError::invalid("flow.files", format!("{}: {msg}", file.display()))
}

impl PyReader {
    fn call<'py>(&self, py: Python<'py>, r: &FieldRequest<'_>) -> PyResult<Bound<'py, PyAny>> {
        let json = py.import("json")?;
        let request = PyDict::new(py);
        request.set_item("file", r.file.display().to_string())?;
        request.set_item("config", json.call_method1("loads", (r.config_json(),))?)?;
        let region = PyDict::new(py);
        region.set_item("north", r.region.north.to_vec())?;
        region.set_item("east", r.region.east.to_vec())?;
        region.set_item("depth", r.region.depth.to_vec())?;
        region.set_item("time", r.region.time.to_vec())?;
        request.set_item("region", region)?;
        request.set_item("max_values", r.max_values)?;
        self.func.bind(py).call1((request,))
    }
}

fn axis(d: &Bound<'_, PyAny>, key: &str) -> PyResult<Vec<f64>> {
    let a: PyReadonlyArray1<'_, f64> = d.get_item(key)?.extract()?;
    Ok(a.as_array().to_vec())
}

impl FieldReader for PyReader {
    fn read(&self, r: &FieldRequest<'_>) -> Result<RawField, CoreScenarioError> {
        Python::attach(|py| {
            let out = match self.call(py, r) {
                Ok(o) => o,
                Err(e) => {
                    // The reader's own errors name the file already; anything else (a
                    // corrupt file, an I/O error) is named here.
                    let is_ours = e.is_instance_of::<crate::error::ScenarioError>(py);
                    let msg = e.value(py).to_string();
                    let passes = !e.is_instance_of::<pyo3::exceptions::PyException>(py)
                        || e.is_instance_of::<pyo3::exceptions::PyMemoryError>(py);
                    if passes {
                        // Ctrl-C, SystemExit, MemoryError: the caller gets them as they are.
                        crate::error::stash(e);
                        return Err(CoreScenarioError::Memory(format!(
                            "{}: reading was interrupted",
                            r.file.display()
                        )));
                    }
                    if is_ours {
                        return Err(CoreScenarioError::invalid("flow.files", msg));
                    }
                    let kind = e
                        .get_type(py)
                        .name()
                        .map_or("error".into(), |n| n.to_string());
                    return Err(invalid(r.file, format!("cannot be read ({kind}: {msg})")));
                }
            };
            let get = || -> PyResult<RawField> {
                let v: PyReadonlyArrayDyn<'_, f32> = out.get_item("velocity")?.extract()?;
                let shape = v.as_array().shape().to_vec();
                let time = axis(&out, "time")?;
                let depth = axis(&out, "depth")?;
                let north = axis(&out, "north")?;
                let east = axis(&out, "east")?;
                let want = [time.len(), depth.len(), north.len(), east.len(), 3];
                if shape != want {
                    return Err(pyo3::exceptions::PyValueError::new_err(format!(
                        "velocity has shape {shape:?}, the axes need {want:?}"
                    )));
                }
                Ok(RawField {
                    time,
                    depth,
                    north,
                    east,
                    velocity: match v.as_slice() {
                        Ok(s) => s.to_vec(),
                        Err(_) => v.as_array().iter().copied().collect(),
                    },
                    sha256: out.get_item("sha256")?.extract()?,
                    description: out.get_item("description")?.extract()?,
                })
            };
            get().map_err(|e| invalid(r.file, format!("the reader's arrays: {}", e.value(py))))
        })
    }

    fn data_dir(&self) -> Option<PathBuf> {
        self.data_dir.clone()
    }
}

/// Register the callable that reads gridded flow files: `reader(request) -> dict` (see
/// `shoal.currents.read_field`); relative field paths of presets resolve against `data_dir`.
#[pyfunction]
#[pyo3(signature = (reader, data_dir = None))]
pub(crate) fn _register_field_reader(reader: Py<PyAny>, data_dir: Option<PathBuf>) {
    shoal_core::grid::set_reader(std::sync::Arc::new(PyReader {
        func: reader,
        data_dir,
    }));
}
