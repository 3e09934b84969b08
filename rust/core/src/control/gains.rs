//! The controllers' gains and settings as data (the `[controller]` section): every field has
//! its default, so a scenario names only what it changes.

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::vehicle::VehicleParams;

/// Gains of the adaptive super-twisting SMC, per DOF in the order x y z φ θ ψ (in the
/// three-thruster mode the x slot holds the surge-speed loop).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmcGains {
    /// Λ of the sliding surface σ = ε̇ + 2Λε + Λ²∫ε (eq. 15; the paper's M).
    pub surface: [f64; 6],
    /// Super-twisting gain λ (N or N·m per |σ|^ρ), eq. 12.
    pub lambda: [f64; 6],
    /// Exponent ρ (0 < ρ ≤ 0.5), eq. 12–14.
    pub rho: f64,
    /// Saturation level σ₀ of u1, eq. 12.
    pub sigma0: f64,
    /// Super-twisting integral gain W (eq. 13), normalised: −W·f_max·sign σ per second.
    pub w: f64,
    /// K of the adaptive term u2 = f̃ − Kσ, eq. 20.
    pub k: [f64; 6],
    /// Γ of the adaptive law d/dt f̃ = −Γσ, eq. 21.
    pub gamma: [f64; 6],
    /// Bound of f̃ (the paper's u_max, eq. 13): beyond it f̃ decays (d/dt f̃ = −f̃).
    pub f_max: [f64; 6],
    /// Anti-windup bound of ∫ε.
    pub integral_limit: [f64; 6],
    /// How the law is discretised at the control step: `"implicit"` (the default: the sign and
    /// power terms are evaluated at the σ the step will reach, docs/control.md) or
    /// `"explicit"` (evaluated at the sampled σ, the textbook forward-Euler reading, which
    /// chatters at control_dt = 0.1 s).
    pub discretization: Discretization,
    /// The implicit law's assumed response of σ to the command, as a multiple of the nominal
    /// model's (≥ 1): sized for the plant being up to this much more responsive than the
    /// nominal model and for the thrusters' lag, so a step never overshoots σ = 0.
    pub response_margin: f64,
    /// Boundary layer of the implicit law's super-twisting integral (σ units): inside
    /// |σ⁺| < this, sign σ⁺ becomes σ⁺ / layer; 0 = the pure set-valued sign.
    pub sign_layer: f64,
}

/// The discretisation of the adaptive super-twisting law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Discretization {
    #[default]
    Implicit,
    Explicit,
}

impl Default for SmcGains {
    fn default() -> Self {
        Self {
            surface: [0.5, 0.5, 0.5, 1.0, 1.0, 1.0],
            lambda: [10.0, 10.0, 10.0, 0.2, 2.0, 2.0],
            rho: 0.36,
            sigma0: 0.1,
            w: 0.3,
            k: [50.0, 50.0, 50.0, 0.5, 10.0, 10.0],
            gamma: [50.0, 50.0, 50.0, 0.5, 10.0, 20.0],
            f_max: [60.0, 60.0, 60.0, 2.0, 10.0, 10.0],
            integral_limit: [1.0, 1.0, 1.0, 0.2, 0.2, 0.2],
            discretization: Discretization::Implicit,
            response_margin: 1.5,
            sign_layer: 0.01,
        }
    }
}

/// Gains of the traditional first-order SMC (σ = ε̇ + Λε, u = −K_s sign σ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TraditionalGains {
    pub surface: [f64; 6],
    /// Switching gain K_s (N, N·m).
    pub switching: [f64; 6],
}

impl Default for TraditionalGains {
    fn default() -> Self {
        Self {
            surface: [1.0, 1.0, 1.0, 2.0, 2.0, 2.0],
            switching: [45.0, 45.0, 45.0, 0.1, 15.0, 15.0],
        }
    }
}

/// PID gains per DOF on ε (no model; the restoring forces are fed forward).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidGains {
    pub kp: [f64; 6],
    pub ki: [f64; 6],
    pub kd: [f64; 6],
}

impl Default for PidGains {
    fn default() -> Self {
        Self {
            kp: [60.0, 90.0, 90.0, 0.5, 60.0, 60.0],
            ki: [10.0, 15.0, 15.0, 0.05, 2.0, 2.0],
            kd: [80.0, 120.0, 120.0, 0.2, 25.0, 25.0],
        }
    }
}

/// The MPC shell (eq. mpc_1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcConfig {
    /// Prediction horizon N_e (control steps).
    pub horizon: usize,
    /// Weight of tracking the desired σ (error-rate) trajectory.
    pub tracking_weight: f64,
    /// Weight of the change between successive commands (per unit of the actuator limit).
    pub smoothness_weight: f64,
    /// Weight of staying near the SMC command (per unit of the actuator limit).
    pub reference_weight: f64,
    /// Time constant of the desired exponential decay of σ over the horizon (s).
    pub decay_time: f64,
    /// Bound on the position (slot) error along the horizon, per slot (constraint (c); m or
    /// rad; the paper's "maximum acceptable errors for formation tracking"). Never tighter than
    /// 1.05 × the error now, softened by a heavily penalised slack.
    pub error_max: [f64; 6],
    /// What the MPC knows of the water: `path` (the scenario's flow along the predicted path
    /// over the horizon: the forecast), `now` (the current at the vehicle now, held over the
    /// horizon) or `none` (still water; the residual observer takes the current up).
    pub forecast: Forecasting,
    /// Relative error of the forecast current's speed: a per-vehicle gain 1 + N(0, σ²) drawn
    /// at reset (seeded).
    pub forecast_gain_error: f64,
    /// Timing error of the forecast (s): a per-vehicle offset N(0, σ²) drawn at reset.
    pub forecast_time_error: f64,
    /// Gain (per control step, 0..1) of the MPC's residual-force observer: each step the
    /// residual moves this fraction of the way to what explains the last step's prediction
    /// error.
    pub observer_gain: f64,
    /// Interior-point iteration limit of the constrained QP; a solve that stops short falls
    /// back to the SMC command.
    pub max_iterations: u32,
}

/// The MPC's knowledge of the water (see `MpcConfig::forecast`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Forecasting {
    #[default]
    Path,
    Now,
    None,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon: 6,
            tracking_weight: 1000.0,
            smoothness_weight: 3.0,
            reference_weight: 0.0,
            decay_time: 0.15,
            error_max: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
            forecast: Forecasting::Path,
            forecast_gain_error: 0.0,
            forecast_time_error: 0.0,
            observer_gain: 0.3,
            max_iterations: 50,
        }
    }
}

/// Guidance of the underactuated three-thruster mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidanceConfig {
    /// Position gain k (1/s) of the velocity command v = ṗ_d + k (p_d − p).
    pub gain: f64,
    /// Speed limit of the velocity command (m/s).
    pub max_speed: f64,
    /// Desired pitch per metre of depth error (rad/m) and per m/s of depth-rate error.
    pub depth_gain: f64,
    pub depth_rate_gain: f64,
    /// Desired pitch per metre-second of integrated depth error (rad/(m·s)).
    pub depth_integral_gain: f64,
    /// Pitch limit of the depth loop (rad).
    pub max_pitch: f64,
    /// Desired pitch moment per rad of pitch error (N·m/rad) and per rad/s of pitch rate.
    pub pitch_gain: f64,
    pub pitch_rate_gain: f64,
    /// Limit of the heave velocity the pitch loop may ask for (m/s).
    pub max_heave: f64,
    /// Limit of the crab angle the propeller-and-fins guidance compensates (rad).
    #[serde(skip_serializing_if = "is_default_max_crab")]
    pub max_crab: f64,
    /// Time constant of its low-pass filter (s).
    #[serde(skip_serializing_if = "is_default_crab_time")]
    pub crab_time_constant: f64,
    /// How the propeller-and-fins guidance learns the current it flies in: `"crab"` (the crab
    /// angle of the DVL's ground velocity, low-passed) or `"measured"` (the water velocity
    /// where the vehicle is, as a DVL's bottom track against its water track gives it).
    #[serde(skip_serializing_if = "is_default_current")]
    pub current: CurrentSource,
}

/// What the propeller-and-fins guidance knows of the current (see `GuidanceConfig::current`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurrentSource {
    #[default]
    Crab,
    Measured,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_current(x: &CurrentSource) -> bool {
    *x == CurrentSource::Crab
}

// The propeller-and-fins keys are written out only when set (the other modes' files stay as
// they were).
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_max_crab(x: &f64) -> bool {
    *x == GuidanceConfig::default().max_crab
}
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_crab_time(x: &f64) -> bool {
    *x == GuidanceConfig::default().crab_time_constant
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        Self {
            gain: 0.6,
            max_speed: 2.0,
            depth_gain: 0.3,
            depth_rate_gain: 0.6,
            depth_integral_gain: 0.0,
            max_pitch: 0.35,
            pitch_gain: 6.0,
            pitch_rate_gain: 6.0,
            max_heave: 0.3,
            max_crab: 0.6,
            crab_time_constant: 10.0,
            current: CurrentSource::Crab,
        }
    }
}

/// The `[controller]` section: gains of every controller kind, shared by all vehicles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Relative parameter error of the controllers' nominal model: masses and inertias
    /// × (1 + e), damping × (1 − e) (the quadratic couplings excepted, a known lapse:
    /// [`ControllerConfig::nominal_params`]), buoyancy assumed equal to weight. In (−0.9, 0.9).
    pub model_error: f64,
    pub smc: SmcGains,
    pub traditional: TraditionalGains,
    pub pid: PidGains,
    pub mpc: MpcConfig,
    pub guidance: GuidanceConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            model_error: 0.2,
            smc: SmcGains::default(),
            traditional: TraditionalGains::default(),
            pid: PidGains::default(),
            mpc: MpcConfig::default(),
            guidance: GuidanceConfig::default(),
        }
    }
}

fn check_arr(field: &str, v: &[f64], allow_zero: bool) -> Result<(), ScenarioError> {
    for (i, x) in v.iter().enumerate() {
        if !x.is_finite() || *x < 0.0 || (!allow_zero && *x == 0.0) {
            return Err(ScenarioError::invalid(
                format!("controller.{field}[{i}]"),
                format!(
                    "must be finite and {}, got {x}",
                    if allow_zero { "≥ 0" } else { "> 0" }
                ),
            ));
        }
    }
    Ok(())
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !(self.model_error.is_finite() && self.model_error > -0.9 && self.model_error < 0.9) {
            return Err(ScenarioError::invalid(
                "controller.model_error",
                format!("must lie in (−0.9, 0.9), got {}", self.model_error),
            ));
        }
        let s = &self.smc;
        check_arr("smc.surface", &s.surface, false)?;
        check_arr("smc.lambda", &s.lambda, true)?;
        check_arr("smc.k", &s.k, true)?;
        check_arr("smc.gamma", &s.gamma, true)?;
        check_arr("smc.f_max", &s.f_max, true)?;
        check_arr("smc.integral_limit", &s.integral_limit, true)?;
        if !(s.rho > 0.0 && s.rho <= 1.0) {
            return Err(ScenarioError::invalid(
                "controller.smc.rho",
                format!(
                    "must lie in (0, 1] (the paper's convergence condition is ρ ≤ 0.5), got {}",
                    s.rho
                ),
            ));
        }
        check_arr("smc.sigma0", &[s.sigma0], false)?;
        check_arr("smc.w", &[s.w], true)?;
        check_arr("smc.sign_layer", &[s.sign_layer], true)?;
        if !(s.response_margin.is_finite() && (1.0..=10.0).contains(&s.response_margin)) {
            return Err(ScenarioError::invalid(
                "controller.smc.response_margin",
                format!("must lie in [1, 10], got {}", s.response_margin),
            ));
        }
        check_arr("traditional.surface", &self.traditional.surface, false)?;
        check_arr("traditional.switching", &self.traditional.switching, true)?;
        check_arr("pid.kp", &self.pid.kp, true)?;
        check_arr("pid.ki", &self.pid.ki, true)?;
        check_arr("pid.kd", &self.pid.kd, true)?;
        let m = &self.mpc;
        // A constrained solve costs about horizon³: 20 steps keep the worst one near 10 ms.
        if m.horizon == 0 || m.horizon > 20 {
            return Err(ScenarioError::invalid(
                "controller.mpc.horizon",
                format!("must be in 1..=20, got {}", m.horizon),
            ));
        }
        if m.max_iterations == 0 || m.max_iterations > 200 {
            return Err(ScenarioError::invalid(
                "controller.mpc.max_iterations",
                format!("must be in 1..=200, got {}", m.max_iterations),
            ));
        }
        check_arr(
            "mpc.weights",
            &[m.tracking_weight, m.smoothness_weight, m.reference_weight],
            true,
        )?;
        check_arr("mpc.decay_time", &[m.decay_time], false)?;
        check_arr("mpc.error_max", &m.error_max, false)?;
        if !(m.observer_gain.is_finite() && (0.0..=1.0).contains(&m.observer_gain)) {
            return Err(ScenarioError::invalid(
                "controller.mpc.observer_gain",
                format!("must lie in [0, 1], got {}", m.observer_gain),
            ));
        }
        check_arr(
            "mpc.forecast_errors",
            &[m.forecast_gain_error, m.forecast_time_error],
            true,
        )?;
        check_arr("guidance.gain", &[self.guidance.gain], false)?;
        let g = &self.guidance;
        if !(g.max_crab.is_finite() && (0.0..=std::f64::consts::FRAC_PI_2).contains(&g.max_crab)) {
            return Err(ScenarioError::invalid(
                "controller.guidance.max_crab",
                format!("must lie in [0, π/2] rad, got {}", g.max_crab),
            ));
        }
        check_arr(
            "guidance.crab_time_constant",
            &[g.crab_time_constant],
            false,
        )?;
        check_arr("guidance.max_speed", &[self.guidance.max_speed], false)?;
        Ok(())
    }

    /// The nominal model the controllers use for a plant vehicle, `model_error` = e (the
    /// paper's nominal model that differs from the plant, one scalar for every parameter):
    /// mass, inertias, products of inertia and the weight × (1 + e), added mass × (1 + e), the
    /// linear and quadratic damping diagonals and the linear damping couplings × (1 − e),
    /// buoyancy assumed equal to the nominal weight (the nominal ĝ has no net buoyancy:
    /// docs/control.md). Fins, hull lift, cross-flow drag, the damping fade, density and the
    /// centres are the plant's.
    ///
    /// Against [`nominal_params_per_parameter`] with e = [e, e, −e, any] (its damping error
    /// is signed the other way) it differs in two places only, pinned by the tests below:
    /// - buoyancy, by design: here B̂ = Ŵ = W (1 + e); there B̂ = B (1 + e₃), Ŵ = W (1 + e₀).
    /// - the quadratic damping couplings (Y_r|r|, Z_q|q|, M_w|w|, N_v|v|): the plant's here,
    ///   × (1 + e₂) there. A known lapse, not a design: the couplings came into the vehicle
    ///   model after this function and were never scaled here, so "damping × (1 − e)" holds
    ///   for every damping term but these. Kept as it is: scaling them would change the bits
    ///   of every scenario with a model error on a vehicle that has couplings (the LAUV).
    pub fn nominal_params(&self, plant: &VehicleParams) -> VehicleParams {
        let up = 1.0 + self.model_error;
        let down = 1.0 - self.model_error;
        let mut p = plant.clone();
        p.mass *= up;
        p.inertia = p.inertia.map(|x| x * up);
        p.inertia_products = p.inertia_products.map(|x| x * up);
        p.added_mass = p.added_mass.map(|x| x * up);
        p.linear_damping = p.linear_damping.map(|x| x * down);
        p.quadratic_damping = p.quadratic_damping.map(|x| x * down);
        let c = &mut p.linear_damping_couplings;
        c.y_r *= down;
        c.z_q *= down;
        c.m_w *= down;
        c.n_v *= down;
        p.weight = plant.weight * up;
        p.buoyancy = p.weight;
        p
    }
}

/// The nominal model with separate relative errors `e` = [mass (and inertia), added mass,
/// damping, buoyancy] (`[randomize.parameter_error]`, the ocean tier: each parameter group
/// wrong on its own, docs/ocean.md): masses and inertias × (1 + e₀) (the weight with them),
/// added mass × (1 + e₁), every damping coefficient × (1 + e₂) (the quadratic couplings
/// included), buoyancy × (1 + e₃) (the plant's buoyancy, not the weight: B̂ − Ŵ is the
/// plant's B − W when e₀ = e₃ = 0). Fins, hull lift, cross-flow drag, the damping fade,
/// density and the centres are the plant's.
///
/// Where it differs from [`ControllerConfig::nominal_params`] (buoyancy, by design; the
/// quadratic couplings, a known lapse there) is written there and pinned by the tests below.
pub fn nominal_params_per_parameter(plant: &VehicleParams, e: [f64; 4]) -> VehicleParams {
    let mut p = plant.clone();
    let (m, a, d, b) = (1.0 + e[0], 1.0 + e[1], 1.0 + e[2], 1.0 + e[3]);
    p.mass *= m;
    p.weight *= m;
    p.inertia = p.inertia.map(|x| x * m);
    p.inertia_products = p.inertia_products.map(|x| x * m);
    p.added_mass = p.added_mass.map(|x| x * a);
    p.linear_damping = p.linear_damping.map(|x| x * d);
    p.quadratic_damping = p.quadratic_damping.map(|x| x * d);
    let c = &mut p.linear_damping_couplings;
    c.y_r *= d;
    c.z_q *= d;
    c.m_w *= d;
    c.n_v *= d;
    let q = &mut p.quadratic_damping_couplings;
    q.y_rr *= d;
    q.z_qq *= d;
    q.m_ww *= d;
    q.n_vv *= d;
    p.buoyancy *= b;
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{VEHICLE_PRESETS, vehicle_preset};
    use crate::vehicle::QuadraticCouplings;

    /// Every vehicle preset (the LAUV with its quadratic couplings among them) and a spread of
    /// model errors, with the per-parameter errors set to the model error (damping signed the
    /// other way) and an unrelated buoyancy error.
    fn cases() -> Vec<(String, VehicleParams, f64, VehicleParams, VehicleParams)> {
        let mut out = Vec::new();
        for (name, _) in VEHICLE_PRESETS {
            let plant = vehicle_preset(name).unwrap();
            for e in [0.0, 0.2, -0.3, 0.45, 0.89] {
                let cfg = ControllerConfig {
                    model_error: e,
                    ..ControllerConfig::default()
                };
                let nominal = cfg.nominal_params(&plant);
                let per = nominal_params_per_parameter(&plant, [e, e, -e, 0.17]);
                out.push((name.to_string(), plant.clone(), e, nominal, per));
            }
        }
        out
    }

    #[test]
    fn nominal_models_agree_on_everything_but_buoyancy_and_the_quadratic_couplings() {
        for (name, plant, e, nominal, per) in cases() {
            // Buoyancy, by design: neutral in the model-error model, the plant's (× its own
            // error) in the per-parameter one; the weight follows the mass in both.
            assert_eq!(nominal.buoyancy, nominal.weight, "{name} {e}");
            assert_eq!(nominal.weight, plant.weight * (1.0 + e), "{name} {e}");
            assert_eq!(per.buoyancy, plant.buoyancy * 1.17, "{name} {e}");
            assert_eq!(per.weight, nominal.weight, "{name} {e}");
            // Everything else, bit for bit: a field added to one and not the other fails.
            let mut patched = per.clone();
            patched.buoyancy = nominal.buoyancy;
            patched.quadratic_damping_couplings = nominal.quadratic_damping_couplings;
            assert_eq!(patched, nominal, "{name} {e}");
        }
    }

    #[test]
    fn known_difference_model_error_leaves_the_quadratic_couplings_at_the_plant() {
        // A lapse kept for the same bits (see `ControllerConfig::nominal_params`): the
        // per-parameter model scales Y_r|r|, Z_q|q|, M_w|w|, N_v|v| with the damping, the
        // model-error one does not. Fixing it changes every LAUV scenario's digests; then this
        // test goes, and the one above compares the couplings too.
        let mut seen = false;
        for (name, plant, e, nominal, per) in cases() {
            let q = plant.quadratic_damping_couplings;
            assert_eq!(nominal.quadratic_damping_couplings, q, "{name} {e}");
            let d = 1.0 + -e;
            let scaled = QuadraticCouplings {
                y_rr: q.y_rr * d,
                z_qq: q.z_qq * d,
                m_ww: q.m_ww * d,
                n_vv: q.n_vv * d,
            };
            assert_eq!(per.quadratic_damping_couplings, scaled, "{name} {e}");
            if e != 0.0 && q != QuadraticCouplings::default() {
                assert_ne!(
                    per.quadratic_damping_couplings,
                    nominal.quadratic_damping_couplings
                );
                seen = true;
            }
        }
        // The LAUV (the paper's and the ocean's vehicle) has couplings: the case is real.
        let lauv = vehicle_preset("lauv").unwrap().quadratic_damping_couplings;
        assert_eq!(
            [lauv.y_rr, lauv.z_qq, lauv.m_ww, lauv.n_vv],
            [0.3, -0.3, 1.5, -1.5]
        );
        assert!(seen);
    }
}
