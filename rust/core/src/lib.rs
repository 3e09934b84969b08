//! # shoal-core
//!
//! Shoal's simulation core, pure Rust. It is built in floors; a module imports only from its
//! own floor or below (ARCHITECTURE.md draws the graph, `tests/layers.py --check` enforces it):
//!
//! 1. ground: [`error`], [`rng`] (seeded streams), [`kinematics`], [`limits`], [`state`]
//!    (the plain state types);
//! 2. models: [`vehicle`] (Fossen 6-DOF), [`actuation`] (eq. 24 thrusters, wrench, torpedo),
//!    [`grid`] (gridded fields read from files, checked and interpolated) under [`flow`] (the
//!    meandering jet, layers, raster, uniform, Gauss–Markov, gridded), [`disturbance`],
//!    [`path`], [`formation`], [`sensors`], [`acoustic`] (the leader heard over an acoustic
//!    link), [`navigation`] (DVL dead reckoning and USBL fixes fused), [`metrics`];
//! 3. controllers: [`control`] (the trait and its inputs and outputs; gains as data in
//!    `control::gains`; guidance and allocation maths in `control::guidance`; SMC, MPC, PID);
//! 4. [`scenario`]: the compiled scenario, constant during an episode (the "model");
//! 5. [`data`]: the per-env mutable data (clocks, RNG streams, controller memories);
//! 6. [`kernel`]: the physics of a control step — the lanes and the scalar reference model
//!    behind one dispatch;
//! 7. [`world`]: the batch — build, reset, step over blocks of envs, setters, queries; its
//!    step phases and its saved state in files of their own;
//! 8. [`task`]: the learning task (observations, rewards, episode end), reading the world;
//! 9. [`session`]: a world and its task, and the state JSON that saves both.
//!
//! The model is written out in `docs/model.md`, the controllers in `docs/control.md`.

pub mod acoustic;
pub mod actuation;
pub mod control;
pub mod data;
pub mod disturbance;
pub mod error;
pub mod flow;
pub mod formation;
pub mod grid;
pub mod kernel;
pub mod kinematics;
pub mod limits;
pub mod metrics;
pub mod navigation;
pub mod path;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod session;
pub mod state;
pub mod task;
pub mod vehicle;
pub mod world;

pub use error::{ScenarioError, SimulationError};
pub use scenario::Scenario;
pub use session::Session;
pub use state::{Status, VehicleState};
pub use world::World;
