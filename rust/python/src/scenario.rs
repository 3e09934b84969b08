//! The `Scenario` class: a validated, compiled scenario as a typed, read-only object — what a
//! `World` is built from, and the one way Python reads a scenario's facts or makes a variant
//! of it (`derive`), so no caller parses or edits its TOML text.

use std::path::{Path, PathBuf};

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use shoal_core::Scenario as CoreScenario;
use shoal_core::actuation::Actuator;
use shoal_core::flow::FlowConfig;

use crate::convert::type_name;
use crate::error::{catch, scenario_err};

/// A compiled scenario: `Scenario("paper")`, `Scenario("path/to/file.toml")`,
/// `Scenario.from_toml(text)`. Read-only; `derive` makes another.
#[pyclass(module = "shoal._core", name = "Scenario", frozen)]
pub(crate) struct Scenario {
    pub(crate) inner: CoreScenario,
    /// The folder relative paths resolve against: the file's, `from_toml`'s `base_dir`, none
    /// for a preset.
    pub(crate) base_dir: Option<PathBuf>,
}

/// Load a scenario by the one rule of every entry point (a preset's name, else a path; an
/// `os.PathLike` is always a path), with the folder its relative paths resolve against.
pub(crate) fn load(spec: &Bound<'_, PyAny>) -> PyResult<Scenario> {
    if let Ok(sc) = spec.cast::<Scenario>() {
        let sc = sc.get();
        return Ok(Scenario {
            inner: sc.inner.clone(),
            base_dir: sc.base_dir.clone(),
        });
    }
    let (path, preset) = if let Ok(s) = spec.extract::<String>() {
        let preset = shoal_core::scenario::SCENARIO_PRESETS
            .iter()
            .any(|(n, _)| *n == s);
        (PathBuf::from(s), preset)
    } else if spec.hasattr("__fspath__")? {
        let path: PathBuf = spec
            .py()
            .import("os")?
            .call_method1("fspath", (spec,))?
            .extract()
            .map_err(|_| PyTypeError::new_err("scenario: os.fspath() must give a str path"))?;
        (path, false)
    } else {
        return Err(PyTypeError::new_err(format!(
            "scenario must be a shoal.Scenario, a preset name or a path (str or os.PathLike), \
             got {}",
            type_name(spec)
        )));
    };
    let inner = catch(|| {
        match spec.extract::<String>() {
            Ok(s) => CoreScenario::load(&s), // a preset, else a file (the error lists presets)
            Err(_) => CoreScenario::load_file(&path),
        }
        .map_err(|e| scenario_err(&e))
    })?;
    let base_dir = if preset {
        None
    } else {
        std::path::absolute(&path)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
    };
    Ok(Scenario { inner, base_dir })
}

pub(crate) fn actuation_mode(sc: &CoreScenario) -> &'static str {
    match sc.actuator {
        Actuator::Wrench { .. } => "wrench",
        Actuator::Thrusters { .. } => "thrusters",
        Actuator::PropellerFins { .. } => "propeller_fins",
    }
}

/// A TOML value as the Python object `tomllib` would give (a datetime as its text).
fn to_python<'py>(py: Python<'py>, v: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        toml::Value::Float(f) => f.into_pyobject(py)?.into_any(),
        toml::Value::Boolean(b) => PyBool::new(py, *b).to_owned().into_any(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any(),
        toml::Value::Array(a) => {
            let list = PyList::empty(py);
            for x in a {
                list.append(to_python(py, x)?)?;
            }
            list.into_any()
        }
        toml::Value::Table(t) => table_to_python(py, t)?.into_any(),
    })
}

fn table_to_python<'py>(py: Python<'py>, t: &toml::Table) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, x) in t {
        d.set_item(k, to_python(py, x)?)?;
    }
    Ok(d)
}

/// A Python value as TOML: str, bool, int, float, list/tuple and dict with str keys. `at`
/// names the place in `overrides` for the error.
fn to_toml(v: &Bound<'_, PyAny>, at: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v.extract().map_err(|_| {
            PyValueError::new_err(format!("{at}: an int beyond TOML's 64-bit range"))
        })?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(dict_to_table(d, at)?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v
            .try_iter()?
            .enumerate()
            .map(|(i, x)| to_toml(&x?, &format!("{at}[{i}]")))
            .collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(items));
    }
    Err(PyTypeError::new_err(format!(
        "{at}: a scenario value is a str, bool, int, float, list or dict, got {}",
        type_name(v)
    )))
}

fn dict_to_table(d: &Bound<'_, PyDict>, at: &str) -> PyResult<toml::Table> {
    let mut t = toml::Table::new();
    for (k, v) in d.iter() {
        let key: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!("{at}: keys are str, got {}", type_name(&k)))
        })?;
        let value = to_toml(&v, &format!("{at}[{key:?}]"))?;
        t.insert(key, value);
    }
    Ok(t)
}

#[pymethods]
impl Scenario {
    /// Scenario(scenario): a preset's name, a path to a scenario file (str or os.PathLike),
    /// or a Scenario (a copy).
    #[new]
    fn new(scenario: &Bound<'_, PyAny>) -> PyResult<Self> {
        load(scenario)
    }

    /// A scenario from TOML text. `base_dir`: the folder that relative paths in the text
    /// (`base`, vehicle `model` files, a gridded flow's files) resolve against.
    #[staticmethod]
    #[pyo3(signature = (text, base_dir = None))]
    fn from_toml(text: &str, base_dir: Option<PathBuf>) -> PyResult<Self> {
        let dir = base_dir.map(|d| std::path::absolute(&d).unwrap_or(d));
        let inner = catch(|| {
            CoreScenario::from_toml(text, "TOML text", dir.as_deref()).map_err(|e| scenario_err(&e))
        })?;
        Ok(Self {
            inner,
            base_dir: dir,
        })
    }

    /// Another scenario from this one: the top-level sections in `drop` removed whole (a
    /// defaulted one then takes its defaults), then `overrides` (a dict shaped like the TOML:
    /// `{"time": {"duration": 30.0}}`) merged over the rest by the rule of `base =` — tables
    /// key by key, a table whose `kind`/`mode` differs replaced whole, arrays replaced — and
    /// the result validated like a file (`ScenarioError` naming the field).
    #[pyo3(signature = (overrides = None, drop = None))]
    fn derive(
        &self,
        overrides: Option<&Bound<'_, PyAny>>,
        drop: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let table = match overrides.filter(|o| !o.is_none()) {
            None => toml::Table::new(),
            Some(o) => {
                let d = o.cast::<PyDict>().map_err(|_| {
                    PyTypeError::new_err(format!(
                        "overrides must be a dict of sections, got {}",
                        type_name(o)
                    ))
                })?;
                dict_to_table(d, "overrides")?
            }
        };
        let drop: Vec<String> = match drop.filter(|d| !d.is_none()) {
            None => Vec::new(),
            Some(d) if d.is_instance_of::<PyString>() => {
                return Err(PyTypeError::new_err(
                    "drop must be a list of section names, got a str",
                ));
            }
            Some(d) => d
                .try_iter()
                .map_err(|_| {
                    PyTypeError::new_err(format!(
                        "drop must be a list of section names, got {}",
                        type_name(d)
                    ))
                })?
                .map(|x| {
                    x?.extract::<String>()
                        .map_err(|_| PyTypeError::new_err("drop: section names are str"))
                })
                .collect::<PyResult<_>>()?,
        };
        let inner = catch(|| {
            self.inner
                .derive(table, &drop, self.base_dir.as_deref())
                .map_err(|e| scenario_err(&e))
        })?;
        Ok(Self {
            inner,
            base_dir: self.base_dir.clone(),
        })
    }

    /// The scenario as self-contained TOML (vehicle models inline, defaults filled in): a
    /// file that loads to this scenario.
    fn to_toml(&self) -> String {
        self.inner.to_toml()
    }

    /// One top-level section as a dict (defaults filled in), None if the scenario has none
    /// (`sections`).
    fn section<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Option<Bound<'py, PyDict>>> {
        if !shoal_core::scenario::SECTIONS.contains(&name) {
            return Err(PyValueError::new_err(format!(
                "no section {name:?} in a scenario (sections: {})",
                shoal_core::scenario::SECTIONS.join(", ")
            )));
        }
        match self.inner.to_table().get(name) {
            Some(toml::Value::Table(t)) => Ok(Some(table_to_python(py, t)?)),
            _ => Ok(None),
        }
    }

    /// The sections the scenario has: the defaulted ones always, an optional one when given.
    #[getter]
    fn sections(&self) -> Vec<&'static str> {
        self.inner.sections()
    }
    #[getter]
    fn name(&self) -> &str {
        &self.inner.config.name
    }
    #[getter]
    fn description(&self) -> &str {
        &self.inner.config.description
    }
    /// The folder relative paths resolve against (None for a preset or text without one).
    #[getter]
    fn base_dir(&self) -> Option<PathBuf> {
        self.base_dir.clone()
    }
    #[getter]
    fn physics_dt(&self) -> f64 {
        self.inner.physics_dt()
    }
    #[getter]
    fn control_dt(&self) -> f64 {
        self.inner.control_dt()
    }
    #[getter]
    fn substeps(&self) -> usize {
        self.inner.substeps
    }
    #[getter]
    fn duration(&self) -> f64 {
        self.inner.config.time.duration
    }
    /// Control steps in an episode: duration / control_dt, rounded.
    #[getter]
    fn control_steps(&self) -> u64 {
        let t = &self.inner.config.time;
        (t.duration / t.control_dt).round() as u64
    }
    /// Workspace corners ((x, y, z) min, (x, y, z) max).
    #[getter]
    fn workspace(&self) -> ([f64; 3], [f64; 3]) {
        let ws = &self.inner.config.workspace;
        (ws.min, ws.max)
    }
    #[getter]
    fn num_vehicles(&self) -> usize {
        self.inner.num_vehicles()
    }
    #[getter]
    fn vehicle_names(&self) -> Vec<String> {
        self.inner
            .config
            .vehicles
            .iter()
            .map(|v| v.name.clone())
            .collect()
    }
    /// The `[[vehicles]]` entries as dicts (name, start position, attitude and body velocity,
    /// the vehicle model inline as `params`, the controller when set).
    #[getter]
    fn vehicles<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let table = self.inner.to_table();
        let Some(toml::Value::Array(entries)) = table.get("vehicles") else {
            return Ok(Vec::new());
        };
        entries
            .iter()
            .filter_map(toml::Value::as_table)
            .map(|t| table_to_python(py, t))
            .collect()
    }
    /// The controller flying each vehicle (`external` = actions from `World.step`).
    #[getter]
    fn controllers(&self) -> Vec<&'static str> {
        self.inner.kinds.iter().map(|k| k.name()).collect()
    }
    #[getter]
    fn actuation_mode(&self) -> &'static str {
        actuation_mode(&self.inner)
    }
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.actuator.action_dim()
    }
    /// Per-component command limit (commands are clipped to ±limit).
    #[getter]
    fn action_limit(&self) -> Vec<f64> {
        self.inner.actuator.bounds()
    }
    /// The `[flow]` kind: "none", "uniform", "meandering_jet", "gauss_markov" or "gridded".
    #[getter]
    fn flow_kind(&self) -> &'static str {
        match self.inner.config.flow {
            FlowConfig::None => "none",
            FlowConfig::Uniform(_) => "uniform",
            FlowConfig::MeanderingJet(_) => "meandering_jet",
            FlowConfig::GaussMarkov(_) => "gauss_markov",
            FlowConfig::Gridded(_) => "gridded",
        }
    }
    /// A gridded flow's field files: `{"files": [...], "test_files": [...]}`, each entry a
    /// field's member files in time order (absolute paths; empty lists for analytic flows).
    #[getter]
    fn flow_files<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let members = |v: &[shoal_core::grid::FileSpec]| -> Vec<Vec<String>> {
            v.iter().map(|f| f.members().to_vec()).collect()
        };
        let (files, test_files) = match &self.inner.config.flow {
            FlowConfig::Gridded(g) => (members(&g.files), members(&g.test_files)),
            _ => (Vec::new(), Vec::new()),
        };
        let d = PyDict::new(py);
        d.set_item("files", files)?;
        d.set_item("test_files", test_files)?;
        Ok(d)
    }
    /// The `[metrics]` settings, defaults filled in.
    #[getter]
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = &self.inner.config.metrics;
        let d = PyDict::new(py);
        d.set_item("convergence_time", m.convergence_time)?;
        d.set_item("score_length", m.score_length)?;
        d.set_item("convergence_threshold", m.convergence_threshold)?;
        d.set_item("collision_distance", m.collision_distance)?;
        Ok(d)
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<Self>()
            .is_ok_and(|o| o.get().inner.to_toml() == self.inner.to_toml())
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let ctor = py
            .import("shoal._core")?
            .getattr("Scenario")?
            .getattr("from_toml")?;
        let args = (self.inner.to_toml(), self.base_dir.clone()).into_pyobject(py)?;
        PyTuple::new(py, [ctor, args.into_any()])
    }

    fn __repr__(&self) -> String {
        format!(
            "Scenario(name={:?}, vehicles={:?}, actuation={:?}, flow={:?})",
            self.inner.config.name,
            self.vehicle_names(),
            actuation_mode(&self.inner),
            self.flow_kind()
        )
    }
}
