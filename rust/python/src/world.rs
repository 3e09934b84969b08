//! The `World` class: a session (a batch of worlds and its learning task) behind a lock and a
//! panic guard; each method converts its arguments (`convert.rs`), calls the core and builds
//! its outputs (`outputs.rs`). Pickling is in `pickle.rs`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, TryLockError};

use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray1, PyArray3, PyReadonlyArray1};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use shoal_core::{Scenario, Session, World as CoreWorld};

use crate::convert::{
    env_arg, finite_times, index_list, int_arg, parse_kind, read_f64_array, refuse_masked,
    seed_list, usize_arg, vehicle_index, vehicle_names,
};
use crate::error::{
    InternalError, SimulationError, catch, panic_message, scenario_err, simulation_err,
};
use crate::outputs::{observation, task_dict};

/// A batch of `num_envs` independent worlds sharing one scenario.
///
/// The world sits behind a lock that a call takes without waiting: a second thread that uses
/// the world while a call runs gets a `SimulationError` saying so, never a race. Every call
/// runs under a panic guard: an internal error (a bug) is raised as `InternalError`, and a world
/// it may have left inconsistent refuses further use until it is reset.
#[pyclass(module = "shoal._core", name = "World", frozen)]
pub(crate) struct World {
    pub(crate) inner: Mutex<Session>,

    pub(crate) poisoned: AtomicBool,
}

/// Follower `i`'s acoustic link (vehicle index; none for the leader).
fn acoustic_link(
    en: &shoal_core::data::EnvState,
    i: usize,
) -> Option<&shoal_core::acoustic::AcousticLink> {
    i.checked_sub(1).and_then(|f| en.acoustic.get(f))
}

/// Run `f` on the session's world (see `with_session`).
fn with_world<R>(
    world: &World,
    resets: bool,
    f: impl FnOnce(&mut CoreWorld) -> PyResult<R>,
) -> PyResult<R> {
    with_session(world, resets, |s| f(s.world_mut()))
}

/// Run `f` on the world: without waiting for the lock (another thread's call is an error), and
/// with panics caught (`InternalError`; the world is then unusable until a reset). `resets`:
/// the call is a reset, which a poisoned world accepts.
fn with_session<R>(
    world: &World,
    resets: bool,
    f: impl FnOnce(&mut Session) -> PyResult<R>,
) -> PyResult<R> {
    let mut guard = match world.inner.try_lock() {
        Ok(g) => g,
        Err(TryLockError::WouldBlock) => {
            return Err(SimulationError::new_err(
                "this World is in use by another thread: a World is not shared between \
                 threads while it works (use one World per thread, or a lock around it)",
            ));
        }
        Err(TryLockError::Poisoned(p)) => p.into_inner(),
    };
    if world.poisoned.load(Ordering::Acquire) && !resets {
        return Err(InternalError::new_err(
            "this World was left inconsistent by an internal error: reset() it (or build a \
             new one) before using it again",
        ));
    }
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&mut guard))) {
        Ok(r) => {
            if resets && r.is_ok() {
                world.poisoned.store(false, Ordering::Release);
            }
            r
        }
        Err(payload) => {
            world.poisoned.store(true, Ordering::Release);
            Err(InternalError::new_err(format!(
                "internal error (a bug in Shoal, please report it): {}; this World must be \
                 reset before it is used again",
                panic_message(payload.as_ref())
            )))
        }
    }
}

fn apply_controllers(w: &mut CoreWorld, controllers: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
    let Some(c) = controllers.filter(|c| !c.is_none()) else {
        return Ok(());
    };
    if let Ok(kind) = c.extract::<String>() {
        let kind = parse_kind(&kind)?;
        for v in 0..w.num_vehicles() {
            w.set_controller(v, kind).map_err(|e| simulation_err(&e))?;
        }
    } else if let Ok(map) = c.cast::<PyDict>() {
        for (k, v) in map.iter() {
            let idx = vehicle_index(w, &k)?;
            let kind: String = v.extract().map_err(|_| {
                PyTypeError::new_err("controllers: values must be controller names")
            })?;
            w.set_controller(idx, parse_kind(&kind)?)
                .map_err(|e| simulation_err(&e))?;
        }
    } else {
        return Err(PyTypeError::new_err(
            "controllers must be a controller name or a dict {vehicle: controller}",
        ));
    }
    Ok(())
}

/// `expert=`: False (the adaptive SMC's own vehicles only), True (every vehicle) or a list of
/// vehicles (names or indices) the expert follows besides them.
fn apply_expert(w: &mut CoreWorld, expert: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
    let Some(x) = expert.filter(|x| !x.is_none()) else {
        return Ok(());
    };
    let vehicles: Vec<usize> = if x.is_instance_of::<pyo3::types::PyBool>() {
        if x.extract::<bool>()? {
            (0..w.num_vehicles()).collect()
        } else {
            Vec::new()
        }
    } else if x.is_instance_of::<pyo3::types::PyString>() || !x.hasattr("__iter__")? {
        return Err(PyTypeError::new_err(format!(
            "expert must be a bool or a list of vehicles (names or indices), got {}",
            crate::convert::type_name(x)
        )));
    } else {
        x.try_iter()?
            .map(|v| vehicle_index(w, &v?))
            .collect::<PyResult<_>>()?
    };
    for v in vehicles {
        w.follow_expert(v, true).map_err(|e| simulation_err(&e))?;
    }
    Ok(())
}

fn build(
    sc: Scenario,
    num_envs: &Bound<'_, PyAny>,
    threads: Option<&Bound<'_, PyAny>>,
    controllers: Option<&Bound<'_, PyAny>>,
    expert: Option<&Bound<'_, PyAny>>,
) -> PyResult<World> {
    let num_envs = usize_arg(num_envs, "num_envs", usize::MAX)?;
    let threads = threads
        .filter(|t| !t.is_none())
        .map(|t| usize_arg(t, "threads", usize::MAX))
        .transpose()?;
    let mut inner =
        catch(|| CoreWorld::new(sc, num_envs, threads).map_err(|e| simulation_err(&e)))?;
    apply_controllers(&mut inner, controllers)?;
    apply_expert(&mut inner, expert)?;
    Ok(World {
        inner: Mutex::new(Session::new(inner)),
        poisoned: AtomicBool::new(false),
    })
}

#[pymethods]
impl World {
    /// World(scenario="paper", num_envs=1, *, threads=None, controllers=None, expert=False):
    /// `scenario` a `Scenario`, a preset's name or a path (str or os.PathLike).
    #[new]
    #[pyo3(signature = (scenario = None, num_envs = None, *, threads = None, controllers = None,
        expert = None))]
    fn new(
        py: Python<'_>,
        scenario: Option<&Bound<'_, PyAny>>,
        num_envs: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        controllers: Option<&Bound<'_, PyAny>>,
        expert: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let sc = match scenario {
            Some(s) => crate::scenario::load(s)?.inner,
            None => catch(|| Scenario::load("paper").map_err(|e| scenario_err(&e)))?,
        };
        let one = 1usize.into_pyobject(py)?.into_any();
        build(sc, num_envs.unwrap_or(&one), threads, controllers, expert)
    }

    /// Build a world from scenario TOML text. `base_dir`: the folder that relative paths in
    /// the text (`base`, vehicle `model` files) resolve against; without it they are errors.
    #[staticmethod]
    #[pyo3(signature = (text, num_envs = None, *, threads = None, controllers = None,
        base_dir = None, expert = None))]
    fn from_toml(
        py: Python<'_>,
        text: &str,
        num_envs: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        controllers: Option<&Bound<'_, PyAny>>,
        base_dir: Option<std::path::PathBuf>,
        expert: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let dir = base_dir.map(|d| std::path::absolute(&d).unwrap_or(d));
        let sc = catch(|| {
            Scenario::from_toml(text, "TOML text", dir.as_deref()).map_err(|e| scenario_err(&e))
        })?;
        let one = 1usize.into_pyobject(py)?.into_any();
        build(sc, num_envs.unwrap_or(&one), threads, controllers, expert)
    }

    /// The controller flying each vehicle (`external` = actions from `step`).
    #[getter]
    fn controllers(&self) -> PyResult<Vec<&'static str>> {
        with_world(self, false, |w| {
            Ok(w.scenario().kinds.iter().map(|k| k.name()).collect())
        })
    }

    /// Fly a vehicle (name or index) with a controller kind from now on.
    fn set_controller(&self, vehicle: &Bound<'_, PyAny>, kind: &str) -> PyResult<()> {
        with_world(self, false, |w| {
            let v = vehicle_index(w, vehicle)?;
            let kind = parse_kind(kind)?;
            w.set_controller(v, kind).map_err(|e| simulation_err(&e))
        })
    }

    /// What the adaptive SMC would command now for every vehicle, in the action space:
    /// (num_envs, num_vehicles, action_dim). Available without stepping, for a world whose
    /// expert follows every vehicle (`World(..., expert=True)`; the vehicles the adaptive SMC
    /// flies are always followed); else a ValueError naming the vehicle.
    fn expert_action<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f64>>> {
        with_world(self, false, |w| {
            let (e, n, a) = (w.num_envs(), w.num_vehicles(), w.action_dim());
            let x = w.expert_actions().map_err(|e| simulation_err(&e))?;
            Ok(Array3::from_shape_vec((e, n, a), x)
                .expect("shape matches")
                .into_pyarray(py))
        })
    }

    /// Whether the expert follows each vehicle (its memory advances with the vehicle, so its
    /// expert action can be read): the vehicles the adaptive SMC flies, and those asked for.
    #[getter]
    fn expert(&self) -> PyResult<Vec<bool>> {
        with_world(self, false, |w| {
            Ok((0..w.num_vehicles()).map(|v| w.follows_expert(v)).collect())
        })
    }

    /// Ask the expert to follow a vehicle (name or index) from now, or stop (`on=False`). A
    /// vehicle it did not follow starts from a fresh memory: ask before `reset` for an expert
    /// that flies the whole episode beside it.
    #[pyo3(signature = (vehicle, on = true))]
    fn follow_expert(&self, vehicle: &Bound<'_, PyAny>, on: bool) -> PyResult<()> {
        with_world(self, false, |w| {
            let v = vehicle_index(w, vehicle)?;
            w.follow_expert(v, on).map_err(|e| simulation_err(&e))
        })
    }

    /// Each vehicle's reference now: "eta", "eta_dot", "eta_ddot" (num_envs, num_vehicles, 6),
    /// in inertial generalised coordinates [x y z φ θ ψ]; for followers, their slots as they
    /// truly are (on the leader's true state when the formation is anchored on it; what a
    /// follower believes is in `control_info()["believed_slot"]`).
    fn references<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_world(self, false, |w| {
            let (e, n) = (w.num_envs(), w.num_vehicles());
            let envs = w.envs();
            let take = |f: &dyn Fn(&shoal_core::control::Reference) -> [f64; 6]| {
                let v: Vec<f64> = envs
                    .iter()
                    .flat_map(|en| en.true_references().iter().flat_map(f))
                    .collect();
                Array3::from_shape_vec((e, n, 6), v).expect("shape matches")
            };
            let d = PyDict::new(py);
            d.set_item("eta", take(&|r| r.eta).into_pyarray(py))?;
            d.set_item("eta_dot", take(&|r| r.eta_dot).into_pyarray(py))?;
            d.set_item("eta_ddot", take(&|r| r.eta_ddot).into_pyarray(py))?;
            Ok(d)
        })
    }

    /// Observation values a learned follower gets after the base block and its previous
    /// action: 1 (the age of the last acoustic packet, s) with `[acoustic]`, else 0.
    #[getter]
    fn observation_extras(&self) -> PyResult<usize> {
        with_world(self, false, |w| {
            Ok(shoal_core::task::observation::observation_extras(w))
        })
    }

    /// What the analytic controllers did at the last step: "sigma", "u1", "u2"
    /// (num_envs, num_vehicles, 6) per DOF, "command" (…, action_dim), "mpc_solved" and
    /// "mpc_micros" (num_envs, num_vehicles). Zeros for external vehicles. And what each
    /// vehicle believes now: "believed_position" (num_envs, num_vehicles, 3), its navigation
    /// solution; "believed_slot" (…, 3), its reference as it knows it; "navigation_sigma"
    /// (…, 3), the navigation filter's position standard deviations (zeros without
    /// `[navigation]`); "current_estimate" (…, 3), the current (inertial, m/s) the vehicle
    /// estimates with `[navigation] current = "water_track"` (zeros with the oracle nowcast or
    /// without `[navigation]`); "packet_age" (num_envs, num_vehicles), seconds since the leader sent
    /// what a follower last heard (0 for the leader and without `[acoustic]`);
    /// "packets_sent" and "packets_received" (num_envs, num_vehicles) int64.
    fn control_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_world(self, false, |w| {
            let (e, n, a) = (w.num_envs(), w.num_vehicles(), w.action_dim());
            let envs = w.envs();
            let take = |f: &dyn Fn(&shoal_core::control::ControlOutput) -> [f64; 6], k: usize| {
                let v: Vec<f64> = envs
                    .iter()
                    .flat_map(|en| en.diag.iter().flat_map(|d| f(d)[..k].to_vec()))
                    .collect();
                Array3::from_shape_vec((e, n, k), v).expect("shape matches")
            };
            let d = PyDict::new(py);
            d.set_item("sigma", take(&|o| o.sigma, 6).into_pyarray(py))?;
            d.set_item("u1", take(&|o| o.u1, 6).into_pyarray(py))?;
            d.set_item("u2", take(&|o| o.u2, 6).into_pyarray(py))?;
            d.set_item("command", take(&|o| o.command, a).into_pyarray(py))?;
            let solved: Vec<bool> = envs
                .iter()
                .flat_map(|en| en.diag.iter().map(|o| o.mpc_solved))
                .collect();
            let micros: Vec<f64> = envs
                .iter()
                .flat_map(|en| en.diag.iter().map(|o| o.mpc_micros))
                .collect();
            d.set_item(
                "mpc_solved",
                numpy::ndarray::Array2::from_shape_vec((e, n), solved)
                    .expect("shape")
                    .into_pyarray(py),
            )?;
            d.set_item(
                "mpc_micros",
                numpy::ndarray::Array2::from_shape_vec((e, n), micros)
                    .expect("shape")
                    .into_pyarray(py),
            )?;
            let per_vehicle3 = |f: &dyn Fn(&shoal_core::data::EnvState, usize) -> [f64; 3]| {
                let v: Vec<f64> = envs
                    .iter()
                    .flat_map(|en| (0..n).flat_map(move |i| f(en, i)))
                    .collect();
                Array3::from_shape_vec((e, n, 3), v).expect("shape matches")
            };
            d.set_item(
                "believed_position",
                per_vehicle3(&|en, i| {
                    let m = &en.measured[i].eta;
                    [m[0], m[1], m[2]]
                })
                .into_pyarray(py),
            )?;
            d.set_item(
                "believed_slot",
                per_vehicle3(&|en, i| {
                    let r = &en.refs[i].eta;
                    [r[0], r[1], r[2]]
                })
                .into_pyarray(py),
            )?;
            d.set_item(
                "navigation_sigma",
                per_vehicle3(&|en, i| {
                    en.nav
                        .get(i)
                        .map_or([0.0; 3], shoal_core::navigation::NavState::position_sigma)
                })
                .into_pyarray(py),
            )?;
            d.set_item(
                "current_estimate",
                per_vehicle3(&|en, i| en.nav.get(i).and_then(|s| s.current).unwrap_or([0.0; 3]))
                    .into_pyarray(py),
            )?;
            let t = w.scenario().physics_dt();
            let age: Vec<f64> = envs
                .iter()
                .flat_map(|en| {
                    (0..n).map(move |i| {
                        acoustic_link(en, i).map_or(0.0, |l| l.age(en.step as f64 * t))
                    })
                })
                .collect();
            let counts = |sent: bool| {
                let v: Vec<i64> = envs
                    .iter()
                    .flat_map(|en| {
                        (0..n).map(move |i| {
                            acoustic_link(en, i).map_or(0, |l| {
                                i64::try_from(if sent { l.sent } else { l.received })
                                    .unwrap_or(i64::MAX)
                            })
                        })
                    })
                    .collect();
                numpy::ndarray::Array2::from_shape_vec((e, n), v).expect("shape")
            };
            d.set_item(
                "packet_age",
                numpy::ndarray::Array2::from_shape_vec((e, n), age)
                    .expect("shape")
                    .into_pyarray(py),
            )?;
            d.set_item("packets_sent", counts(true).into_pyarray(py))?;
            d.set_item("packets_received", counts(false).into_pyarray(py))?;
            Ok(d)
        })
    }

    /// The formation metrics of env `env` since its reset (formulas in docs/control.md): per
    /// follower the Table-2 error statistics, formation-keeping score, convergence time,
    /// control effort and chattering index; min separation, collisions, MPC solves (the MPC's
    /// median solve time is over its latest 4096 solves).
    #[pyo3(signature = (env = None))]
    fn metrics<'py>(
        &self,
        py: Python<'py>,
        env: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let json = with_world(self, false, |w| {
            let e = match env {
                Some(x) => env_arg(w, x)?,
                None => 0,
            };
            Ok(w.metrics_json(e))
        })?;
        py.import("json")?.call_method1("loads", (json,))
    }

    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        with_world(self, false, |w| Ok(w.num_envs()))
    }
    #[getter]
    fn num_vehicles(&self) -> PyResult<usize> {
        with_world(self, false, |w| Ok(w.num_vehicles()))
    }
    #[getter]
    fn action_dim(&self) -> PyResult<usize> {
        with_world(self, false, |w| Ok(w.action_dim()))
    }
    #[getter]
    fn actuation_mode(&self) -> PyResult<&'static str> {
        with_world(self, false, |w| Ok(actuation_mode(w)))
    }
    /// Per-component command limit (commands are clipped to ±limit).
    #[getter]
    fn action_limit<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        with_world(self, false, |w| {
            Ok(w.scenario().actuator.bounds().into_pyarray(py))
        })
    }
    #[getter]
    fn physics_dt(&self) -> PyResult<f64> {
        with_world(self, false, |w| Ok(w.scenario().physics_dt()))
    }
    #[getter]
    fn control_dt(&self) -> PyResult<f64> {
        with_world(self, false, |w| Ok(w.scenario().control_dt()))
    }
    #[getter]
    fn substeps(&self) -> PyResult<usize> {
        with_world(self, false, |w| Ok(w.scenario().substeps))
    }
    #[getter]
    fn duration(&self) -> PyResult<f64> {
        with_world(self, false, |w| Ok(w.scenario().config.time.duration))
    }
    #[getter]
    fn threads(&self) -> PyResult<Option<usize>> {
        with_world(self, false, |w| Ok(w.threads()))
    }
    /// The physics path: "avx512", "avx2", "scalar" (the lane kernel; all give the same bits)
    /// or "reference" (the scalar model env by env). Set "auto" for the best this CPU has.
    #[getter]
    fn kernel(&self) -> PyResult<&'static str> {
        with_world(self, false, |w| Ok(w.kernel().name()))
    }
    #[setter]
    fn set_kernel(&self, name: &str) -> PyResult<()> {
        let k = shoal_core::kernel::dispatch::Kernel::parse(name).ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown kernel {name:?}: expected auto, avx512, avx2, scalar or reference"
            ))
        })?;
        with_world(self, false, |w| {
            w.set_kernel(k).map_err(|e| simulation_err(&e))
        })
    }
    #[getter]
    fn scenario_name(&self) -> PyResult<String> {
        with_world(self, false, |w| Ok(w.scenario().config.name.clone()))
    }
    /// The scenario as self-contained TOML (vehicle models inline).
    #[getter]
    fn scenario_toml(&self) -> PyResult<String> {
        with_world(self, false, |w| Ok(w.scenario().to_toml()))
    }
    /// The scenario this world flies (its controllers as set now), as a `Scenario`.
    #[getter]
    fn scenario(&self) -> PyResult<crate::scenario::Scenario> {
        with_world(self, false, |w| {
            Ok(crate::scenario::Scenario {
                inner: w.scenario().clone(),
                base_dir: None,
            })
        })
    }
    /// The fields of a gridded flow (empty for the analytic flows), one dict per file flown:
    /// `file` (absolute path), `sha256` (of its bytes, what a saved world is checked against),
    /// `shape` (time, depth, north, east nodes), `description`.
    #[getter]
    fn flow_fields<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        with_world(self, false, |w| {
            let Some(g) = w.scenario().flow.grid() else {
                return Ok(Vec::new());
            };
            g.fields
                .iter()
                .map(|f| {
                    let d = PyDict::new(py);
                    d.set_item("file", f.file.display().to_string())?;
                    d.set_item("sha256", &f.sha256)?;
                    d.set_item("shape", f.shape().to_vec())?;
                    d.set_item("description", &f.description)?;
                    Ok(d)
                })
                .collect()
        })
    }
    #[getter]
    fn vehicle_names(&self) -> PyResult<Vec<String>> {
        with_world(self, false, |w| Ok(vehicle_names(w)))
    }
    /// Workspace corners ((x, y, z) min, (x, y, z) max).
    #[getter]
    fn workspace(&self) -> PyResult<([f64; 3], [f64; 3])> {
        with_world(self, false, |w| {
            let ws = &w.scenario().config.workspace;
            Ok((ws.min, ws.max))
        })
    }
    /// Each env's stream key: what its last reset derived from the seed it was given
    /// (docs/robustness.md).
    #[getter]
    fn seeds(&self) -> PyResult<Vec<u64>> {
        with_world(self, false, |w| {
            Ok(w.envs().iter().map(|e| e.seed).collect())
        })
    }

    /// Reset every env. `seed`: an int of any size (env e's stream is derived from the seed
    /// and e), one int per env, or None (fresh entropy). Returns the state dict.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        with_world(self, true, |w| {
            let seeds = seed_list(seed, w.num_envs())?;
            w.reset(&seeds).map_err(|e| simulation_err(&e))?;
            observation(py, w)
        })
    }

    /// Reset the envs in `indices` only, with the given seeds (one per index, each as a
    /// one-env seed) or fresh entropy.
    #[pyo3(signature = (indices, seeds = None))]
    fn reset_envs<'py>(
        &self,
        py: Python<'py>,
        indices: &Bound<'py, PyAny>,
        seeds: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        with_world(self, false, |w| {
            if !w.is_reset() {
                return Err(simulation_err(&shoal_core::SimulationError::NotReset(
                    "reset_envs",
                )));
            }
            let indices = index_list(indices, "indices", w.num_envs())?;
            let seeds = seed_list(seeds, indices.len())?;
            for (&i, &s) in indices.iter().zip(&seeds) {
                w.reset_env(i, s).map_err(|e| simulation_err(&e))?;
            }
            observation(py, w)
        })
    }

    /// One control step of every env. `actions`: (num_envs, num_vehicles, action_dim)
    /// float64 or float32 array, clipped to ±action_limit. The GIL is released while stepping.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let shape = with_world(self, false, |w| {
            Ok([w.num_envs(), w.num_vehicles(), w.action_dim()])
        })?;
        let acts = read_f64_array(actions, "actions", &shape)?;
        py.detach(|| {
            with_world(self, false, |w| {
                w.step(&acts).map_err(|e| simulation_err(&e))
            })
        })?;
        with_world(self, false, |w| observation(py, w))
    }

    /// The current state dict (fresh arrays).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_world(self, false, |w| observation(py, w))
    }

    /// Make this world a learning task (docs/envs.md): `learned` are vehicle indices of
    /// followers (flown `external` from now on); actions are normalised to [−1, 1]
    /// (`residual_scale`: added to the adaptive SMC's command, scaled); `weights` are the
    /// reward weights (formation, effort, smoothness, collision); `expert`: compute the
    /// expert's action for the outputs; `observation_version` (1 or 2) and `controller_state`:
    /// what the observation holds (docs/envs.md); `reward_length`: ℓ of the formation term
    /// (m; None: the scenario's score length).
    #[pyo3(signature = (learned, *, max_episode_steps, residual_scale = None,
        observation_noise = 0.0, leader_delay = None, weights = None, expert = true,
        observation_version = 2, controller_state = false, reward_length = None))]
    #[allow(clippy::too_many_arguments)]
    fn configure_task(
        &self,
        learned: &Bound<'_, PyAny>,
        max_episode_steps: &Bound<'_, PyAny>,
        residual_scale: Option<f64>,
        observation_noise: f64,
        leader_delay: Option<&Bound<'_, PyAny>>,
        weights: Option<(f64, f64, f64, f64)>,
        expert: bool,
        observation_version: u8,
        controller_state: bool,
        reward_length: Option<f64>,
    ) -> PyResult<()> {
        use shoal_core::task::{RewardWeights, TaskConfig};
        let max_episode_steps = int_arg(max_episode_steps, "max_episode_steps", 1 << 53)?;
        let leader_delay = leader_delay
            .map(|d| usize_arg(d, "leader_delay", shoal_core::limits::MAX_DELAY_STEPS))
            .transpose()?
            .unwrap_or(0);
        let weights = weights.map_or_else(RewardWeights::default, |w| RewardWeights {
            formation: w.0,
            effort: w.1,
            smoothness: w.2,
            collision: w.3,
        });
        with_session(self, false, |s| {
            let learned = index_list(learned, "learned", s.world().num_vehicles())?;
            let cfg = TaskConfig {
                learned,
                residual: residual_scale,
                max_episode_steps,
                observation_noise,
                leader_delay,
                weights,
                expert,
                observation: shoal_core::task::ObservationSpec {
                    version: observation_version,
                    controller_state,
                },
                reward_length,
            };
            // The task's rules are the core's (`TaskConfig::validate`).
            s.configure_task(cfg).map_err(|e| simulation_err(&e))
        })
    }

    /// Reset the envs `envs` (all when None) with `seed` (an int: env i of the list gets the
    /// stream of (seed, i); or one int per env) and return the task outputs (see `task_step`).
    #[pyo3(signature = (seed = None, envs = None, *, state = true))]
    fn task_reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        envs: Option<&Bound<'py, PyAny>>,
        state: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let all = envs.is_none_or(PyAnyMethods::is_none);
        with_session(self, all, |s| {
            let num_envs = s.world().num_envs();
            let envs = match envs.filter(|e| !e.is_none()) {
                Some(e) => Some(index_list(e, "envs", num_envs)?),
                None => None,
            };
            let count = envs.as_ref().map_or(num_envs, Vec::len);
            let seeds = seed_list(seed, count)?;
            let out = s
                .task_reset(&seeds, envs.as_deref())
                .map_err(|e| simulation_err(&e))?;
            task_dict(py, s, out, state, false)
        })
    }

    /// One step of the task: `actions` (num_envs, learned, action_dim) in [−1, 1] (clipped).
    /// Returns fresh arrays: "obs" (num_envs, learned, obs_dim) float32, "reward" and its
    /// terms "reward_formation", "reward_effort", "reward_smoothness", "reward_collision",
    /// "slot_distance" (num_envs, learned), "expert" (num_envs, learned, action_dim) float32,
    /// "terminated", "truncated", "collision", "out_of_workspace", "diverged" (num_envs,) bool,
    /// "time" (num_envs,), with `state` (the default) "state": the world's state dict, and
    /// with `vector_info` and one learned follower "vector_info": the Gymnasium vector env's
    /// info of the step (every value with its all-true `_key` mask).
    #[pyo3(signature = (actions, *, state = true, vector_info = false))]
    fn task_step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        state: bool,
        vector_info: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let shape = with_session(self, false, |s| {
            let Some(task) = s.task() else {
                return Err(SimulationError::new_err(
                    "no task configured: call configure_task first",
                ));
            };
            let w = s.world();
            Ok([w.num_envs(), task.config.learned.len(), w.action_dim()])
        })?;
        let acts = read_f64_array(actions, "actions", &shape)?;
        let out = py.detach(|| {
            with_session(self, false, |s| {
                s.task_step(&acts).map_err(|e| simulation_err(&e))
            })
        })?;
        with_session(self, false, |s| task_dict(py, s, out, state, vector_info))
    }

    /// The task outputs for the current state without stepping (zero rewards).
    fn task_observe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_session(self, false, |s| {
            let out = s.task_observe().map_err(|e| simulation_err(&e))?;
            task_dict(py, s, out, true, false)
        })
    }

    /// Overwrite one vehicle's pose and body velocity; its measurement, the references, the
    /// controllers' next commands and the expert action follow the new state at once.
    fn set_vehicle_state(
        &self,
        env: &Bound<'_, PyAny>,
        vehicle: &Bound<'_, PyAny>,
        position: [f64; 3],
        attitude: [f64; 3],
        body_velocity: [f64; 6],
    ) -> PyResult<()> {
        with_world(self, false, |w| {
            let e = env_arg(w, env)?;
            let v = vehicle_index(w, vehicle)?;
            let mut eta = [0.0; 6];
            eta[..3].copy_from_slice(&position);
            eta[3..].copy_from_slice(&attitude);
            w.set_vehicle_state(e, v, eta, body_velocity)
                .map_err(|e| simulation_err(&e))
        })
    }

    /// Water velocity (inertial) seen by env `env` at points (x, y, z) and times t: 1-D float64
    /// arrays of one length. Returns (u, v, w).
    #[pyo3(signature = (x, y, z, t, env = None))]
    fn flow_velocity<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        y: &Bound<'py, PyAny>,
        z: &Bound<'py, PyAny>,
        t: &Bound<'py, PyAny>,
        env: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        for (name, a) in [("x", x), ("y", y), ("z", z), ("t", t)] {
            refuse_masked(a, name)?;
        }
        let arr = |a: &Bound<'py, PyAny>, name: &str| -> PyResult<PyReadonlyArray1<'py, f64>> {
            a.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "flow_velocity: {name} must be a 1-D float64 numpy array"
                ))
            })
        };
        let (x, y, z, t) = (arr(x, "x")?, arr(y, "y")?, arr(z, "z")?, arr(t, "t")?);
        let (x, y, z, t) = (x.as_array(), y.as_array(), z.as_array(), t.as_array());
        let n = x.len();
        if y.len() != n || z.len() != n || t.len() != n {
            return Err(PyValueError::new_err(
                "flow_velocity: x, y, z and t must have the same length",
            ));
        }
        for (name, a) in [("x", &x), ("y", &y), ("z", &z), ("t", &t)] {
            finite_times(a, &format!("flow_velocity: {name}"))?;
        }
        let [u, v, w] = with_world(self, false, |w| {
            let e = match env {
                Some(x) => env_arg(w, x)?,
                None => 0,
            };
            let mut out = [Vec::new(), Vec::new(), Vec::new()];
            for o in &mut out {
                reserve(o, n, "flow_velocity's outputs")?;
            }
            for i in 0..n {
                let v = w.flow_velocity(e, [x[i], y[i], z[i]], t[i]);
                for k in 0..3 {
                    out[k].push(v[k]);
                }
            }
            Ok(out)
        })?;
        PyTuple::new(
            py,
            [u.into_pyarray(py), v.into_pyarray(py), w.into_pyarray(py)],
        )
    }

    /// Disturbance force (inertial, N) on `vehicle` of `env` at times `t`: shape (len(t), 3).
    fn disturbance_force<'py>(
        &self,
        py: Python<'py>,
        env: &Bound<'py, PyAny>,
        vehicle: &Bound<'py, PyAny>,
        t: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        refuse_masked(t, "t")?;
        let t: PyReadonlyArray1<'py, f64> = t.extract().map_err(|_| {
            PyTypeError::new_err("disturbance_force: t must be a 1-D float64 numpy array")
        })?;
        let t = t.as_array();
        finite_times(&t, "disturbance_force: t")?;
        let out = with_world(self, false, |w| {
            let e = env_arg(w, env)?;
            let v = vehicle_index(w, vehicle)?;
            let mut out = Vec::new();
            reserve(
                &mut out,
                t.len().saturating_mul(3),
                "disturbance_force's output",
            )?;
            for &ti in &t {
                out.extend_from_slice(&w.disturbance_force(e, v, ti));
            }
            Ok(out)
        })?;
        Ok(numpy::ndarray::Array2::from_shape_vec((t.len(), 3), out)
            .expect("shape matches")
            .into_pyarray(py))
    }

    /// Make env `env`'s next step fail inside the core ("control", "physics" or
    /// "bookkeeping"): for the tests of the step's guards.
    fn _inject_fault(&self, env: &Bound<'_, PyAny>, phase: &str) -> PyResult<()> {
        use shoal_core::data::Fault;
        let phase = match phase {
            "control" => Fault::Control,
            "physics" => Fault::Physics,
            "bookkeeping" => Fault::Bookkeeping,
            _ => return Err(PyValueError::new_err(format!("unknown phase {phase:?}"))),
        };
        with_world(self, false, |w| {
            let e = env_arg(w, env)?;
            w.inject_fault(e, phase).map_err(|e| simulation_err(&e))
        })
    }

    /// Panic inside a call (for the tests of the binding's guard).
    fn _panic_for_test(&self) -> PyResult<()> {
        with_world(self, false, |_| -> PyResult<()> {
            panic!("requested by _panic_for_test");
        })
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let module = py.import("shoal._core")?;
        let ctor = module.getattr("_world_from_state")?;
        let args = with_session(self, false, |s| {
            let w = s.world();
            let (toml, json) = (w.scenario().to_toml(), s.state_json());
            // A pickle that could not be loaded again is refused here, when it is made.
            let (text_limit, state_limit) = (
                shoal_core::limits::MAX_TEXT_BYTES,
                shoal_core::limits::MAX_STATE_BYTES,
            );
            if toml.len() > text_limit || json.len() > state_limit {
                return Err(PyValueError::new_err(format!(
                    "this World's saved form ({} bytes of scenario TOML, {} of state JSON) is \
                     more than the limits a pickle is loaded with (shoal._core.MAX_TEXT_BYTES = \
                     {text_limit}, shoal._core.MAX_STATE_BYTES = {state_limit})",
                    toml.len(),
                    json.len()
                )));
            }
            Ok((toml, json, w.threads()))
        })?;
        PyTuple::new(py, [ctor, args.into_pyobject(py)?.into_any()])
    }

    fn __repr__(&self) -> PyResult<String> {
        with_world(self, false, |w| {
            Ok(format!(
                "World(scenario={:?}, num_envs={}, vehicles={:?}, actuation={:?})",
                w.scenario().config.name,
                w.num_envs(),
                vehicle_names(w),
                actuation_mode(w)
            ))
        })
    }
}

/// Room for `n` values in `v`, or a `MemoryError` naming `what` (an output sized by the input).
fn reserve(v: &mut Vec<f64>, n: usize, what: &str) -> PyResult<()> {
    v.try_reserve_exact(n).map_err(|_| {
        pyo3::exceptions::PyMemoryError::new_err(format!(
            "out of memory allocating {what} ({n} values)"
        ))
    })
}

fn actuation_mode(w: &CoreWorld) -> &'static str {
    crate::scenario::actuation_mode(w.scenario())
}
