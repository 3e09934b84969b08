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
    digest: Option<Py<PyAny>>,
    data_dir: Option<PathBuf>,
}

/// A Python error from the reader as the core's error: the reader's own `ScenarioError`s
/// name the file already; Ctrl-C, SystemExit and MemoryError are stashed for the caller as
/// they are; anything else (a corrupt file, an I/O error) is named here.
fn reader_error(py: Python<'_>, file: &std::path::Path, e: PyErr) -> CoreScenarioError {
    let msg = e.value(py).to_string();
    let passes = !e.is_instance_of::<pyo3::exceptions::PyException>(py)
        || e.is_instance_of::<pyo3::exceptions::PyMemoryError>(py);
    if passes {
        crate::error::stash(e);
        return CoreScenarioError::Memory(format!("{}: reading was interrupted", file.display()));
    }
    if e.is_instance_of::<crate::error::ScenarioError>(py) {
        return CoreScenarioError::invalid("flow.files", msg);
    }
    let kind = e
        .get_type(py)
        .name()
        .map_or("error".into(), |n| n.to_string());
    invalid(file, format!("cannot be read ({kind}: {msg})"))
}

fn invalid(file: &std::path::Path, msg: impl std::fmt::Display) -> CoreScenarioError {
    CoreScenarioError::invalid("flow.files", format!("{}: {msg}", file.display()))
}

impl PyReader {
    fn call<'py>(&self, py: Python<'py>, r: &FieldRequest<'_>) -> PyResult<Bound<'py, PyAny>> {
        let json = py.import("json")?;
        let request = PyDict::new(py);
        request.set_item("file", r.file.display().to_string())?;
        let text = |f: &PathBuf| f.display().to_string();
        request.set_item("files", r.files.iter().map(text).collect::<Vec<_>>())?;
        request.set_item(
            "components",
            r.components
                .iter()
                .map(|c| c.iter().map(text).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
        )?;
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
                Err(e) => return Err(reader_error(py, r.file, e)),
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
                    land: match out.get_item("land") {
                        Ok(l) if !l.is_none() => {
                            let l: PyReadonlyArrayDyn<'_, bool> = l.extract()?;
                            l.as_array().iter().copied().collect()
                        }
                        _ => Vec::new(),
                    },
                })
            };
            get().map_err(|e| invalid(r.file, format!("the reader's arrays: {}", e.value(py))))
        })
    }

    fn digest(&self, file: &std::path::Path) -> Result<Option<String>, CoreScenarioError> {
        let Some(f) = &self.digest else {
            return Ok(None);
        };
        Python::attach(|py| {
            f.bind(py)
                .call1((file.display().to_string(),))
                .and_then(|d| d.extract::<String>())
                .map(Some)
                .map_err(|e| reader_error(py, file, e))
        })
    }

    fn data_dir(&self) -> Option<PathBuf> {
        self.data_dir.clone()
    }
}

/// Register the callable that reads gridded flow files: `reader(request) -> dict` (see
/// `shoal.currents.read_field`), and `digest(path) -> str`, the SHA-256 of a file's content
/// (worlds of the same content, configuration and region share one field); relative field
/// paths of presets resolve against `data_dir`.
#[pyfunction]
#[pyo3(signature = (reader, data_dir = None, digest = None))]
pub(crate) fn _register_field_reader(
    reader: Py<PyAny>,
    data_dir: Option<PathBuf>,
    digest: Option<Py<PyAny>>,
) {
    shoal_core::grid::set_reader(std::sync::Arc::new(PyReader {
        func: reader,
        digest,
        data_dir,
    }));
}
