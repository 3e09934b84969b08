//! The guidance and allocation maths the controllers share: error coordinates and the sliding
//! surface, the three-thruster guidance (speed, course, depth/pitch), the allocation of a body
//! force to the actuators.

use crate::actuation::{Actuator, Allocation};
use crate::kinematics::Attitude;
use crate::vehicle::VehicleModel;

use super::gains::{CurrentSource, GuidanceConfig};
use super::{ControlInput, ControllerState};

/// Wrap an angle to (−π, π] ([`crate::kinematics::wrap_angle`]).
pub fn wrap(a: f64) -> f64 {
    crate::kinematics::wrap_angle(a)
}

/// Body-frame current ν_c1 = Rᵀ v_c of the inertial water velocity `vc`.
pub fn body_current(att: &Attitude, vc: [f64; 3]) -> [f64; 3] {
    let r = att.rotation();
    [
        r[(0, 0)] * vc[0] + r[(1, 0)] * vc[1] + r[(2, 0)] * vc[2],
        r[(0, 1)] * vc[0] + r[(1, 1)] * vc[1] + r[(2, 1)] * vc[2],
        r[(0, 2)] * vc[0] + r[(1, 2)] * vc[1] + r[(2, 2)] * vc[2],
    ]
}

/// The quantities every law is built from, in the coordinates the actuation mode controls.
#[derive(Debug, Clone)]
pub struct Surface {
    /// Tracking error ε, its rate ε̇ and its (clamped) integral, per DOF slot.
    pub eps: [f64; 6],
    pub eps_dot: [f64; 6],
    pub integral: [f64; 6],
    /// DOF slots the law acts on.
    pub active: [bool; 6],
    /// The vehicle's attitude (sines and cosines).
    pub att: Attitude,
    /// Maps generalised forces in the slot coordinates to the body wrench (J^T or I).
    pub to_body: [[f64; 6]; 6],
    /// Maps body rates to slot-coordinate rates (J or I).
    pub from_body: [[f64; 6]; 6],
    /// The map from slot accelerations to the body acceleration and its bias (−J⁻¹J̇ν):
    /// ν̇ = accel_map · (slot accelerations) + accel_bias.
    pub accel_map: [[f64; 6]; 6],
    pub accel_bias: [f64; 6],
    /// The slots' desired accelerations (feed-forward), e.g. η̈_d.
    pub ddot_d: [f64; 6],
    /// The water velocity (body axes) the law knows of: zero (still water assumed) unless the
    /// guidance measures the current (`[controller.guidance] current = "measured"`).
    pub water: [f64; 3],
}

/// ∂M/∂w of the nominal model at surge speed u: the pitch moment a heave velocity produces
/// (Munk moment and fin lift; positive = nose up for downward heave).
pub fn pitch_moment_per_heave(model: &VehicleModel, u: f64, att: &Attitude) -> f64 {
    let dw = 1e-3;
    let a = model.bias(&[u, 0.0, dw, 0.0, 0.0, 0.0], att);
    let b = model.bias(&[u, 0.0, -dw, 0.0, 0.0, 0.0], att);
    -(a[4] - b[4]) / (2.0 * dw)
}

/// Slots whose error is a velocity error (first-order surfaces) under the guidance rule:
/// surge speed and heave velocity.
pub fn is_speed_slot(guided: bool, i: usize) -> bool {
    guided && (i == 0 || i == 2)
}

/// Do the controllers fly this actuator through the course/speed/depth guidance rule (the
/// torpedo), rather than allocating a body force?
pub fn is_guided(a: &Actuator) -> bool {
    matches!(
        a,
        Actuator::Thrusters {
            allocation: Allocation::Guidance,
            ..
        } | Actuator::PropellerFins { .. }
    )
}

/// Is this a force-allocated three-thruster actuator (the paper's eq. 24 reading): only the
/// translational DOFs are controlled?
pub fn is_force_allocated(a: &Actuator) -> bool {
    matches!(
        a,
        Actuator::Thrusters {
            allocation: Allocation::Force,
            ..
        }
    )
}

fn matvec(m: &[[f64; 6]; 6], v: &[f64; 6]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (o, row) in out.iter_mut().zip(m) {
        *o = row.iter().zip(v).map(|(a, b)| a * b).sum();
    }
    out
}

/// The vehicle's attitude and the rates its motion gives: η̇ = J ν split into ṗ = R v and
/// Θ̇ = T ω, with T's pieces (the pitch cosine kept off its singularity).
struct Rates {
    att: Attitude,
    rot: nalgebra::Matrix3<f64>,
    v: [f64; 3],
    w: [f64; 3],
    pdot: [f64; 3],
    thdot: [f64; 3],
    tmat: [[f64; 3]; 3],
    ctheta: f64,
    ttheta: f64,
}

fn rates(eta: &[f64; 6], nu: &[f64; 6]) -> Rates {
    let att = Attitude::new(eta[3], eta[4], eta[5]);
    let rot = att.rotation();
    let v = [nu[0], nu[1], nu[2]];
    let w = [nu[3], nu[4], nu[5]];
    // η̇ = J ν
    let pdot = [
        rot[(0, 0)] * v[0] + rot[(0, 1)] * v[1] + rot[(0, 2)] * v[2],
        rot[(1, 0)] * v[0] + rot[(1, 1)] * v[1] + rot[(1, 2)] * v[2],
        rot[(2, 0)] * v[0] + rot[(2, 1)] * v[1] + rot[(2, 2)] * v[2],
    ];
    let ctheta = att
        .ctheta
        .abs()
        .max(crate::kinematics::PITCH_SINGULARITY_COS)
        .copysign(att.ctheta);
    let ttheta = att.stheta / ctheta;
    let (sphi, cphi) = (att.sphi, att.cphi);
    let tmat = [
        [1.0, sphi * ttheta, cphi * ttheta],
        [0.0, cphi, -sphi],
        [0.0, sphi / ctheta, cphi / ctheta],
    ];
    let thdot = [
        tmat[0][0] * w[0] + tmat[0][1] * w[1] + tmat[0][2] * w[2],
        tmat[1][1] * w[1] + tmat[1][2] * w[2],
        tmat[2][1] * w[1] + tmat[2][2] * w[2],
    ];
    Rates {
        att,
        rot,
        v,
        w,
        pdot,
        thdot,
        tmat,
        ctheta,
        ttheta,
    }
}

/// Build the error coordinates for the actuation mode. In wrench mode the slots are η itself
/// (x y z φ θ ψ, all active). In the three-thruster mode a guidance rule turns the position
/// reference into a course and a speed (see docs/control.md): slot 0 is the surge-speed error,
/// slot 2 the depth error, slot 5 the course error; the others are inactive. One function per
/// mode fills the slots (`finned_guidance`, `thruster_guidance`, `pose_tracking`); the
/// force-allocated thrusters then mask the attitude, and the integral is kept here.
pub fn surface(
    input: &ControlInput<'_>,
    guidance: &GuidanceConfig,
    state: &mut ControllerState,
    integral_limit: &[f64; 6],
) -> Surface {
    let k = rates(input.eta, input.nu);
    let mut s = Surface {
        eps: [0.0; 6],
        eps_dot: [0.0; 6],
        integral: state.integral,
        active: [true; 6],
        att: k.att,
        to_body: [[0.0; 6]; 6],
        from_body: [[0.0; 6]; 6],
        accel_map: [[0.0; 6]; 6],
        accel_bias: [0.0; 6],
        ddot_d: input.reference.eta_ddot,
        water: [0.0; 3],
    };
    if input.actuator.has_fins() {
        finned_guidance(input, guidance, state, &mut s, k.pdot, k.thdot);
    } else if is_guided(input.actuator) {
        thruster_guidance(input, guidance, state, &mut s, &k);
    } else {
        pose_tracking(input, &mut s, &k);
    }
    if is_force_allocated(input.actuator) {
        // Three thrusters allocated on the body force: position only; the attitude is left to
        // the hull's own dynamics (roll and pitch restoring, fin weathervaning in yaw).
        s.active = [true, true, true, false, false, false];
        for i in 3..6 {
            s.eps[i] = 0.0;
            s.eps_dot[i] = 0.0;
            s.ddot_d[i] = 0.0;
        }
    }
    // Integral with anti-windup (clamped), on active slots.
    for i in 0..6 {
        if s.active[i] {
            let lim = integral_limit[i];
            s.integral[i] = (s.integral[i] + s.eps[i] * input.dt).clamp(-lim, lim);
        } else {
            s.integral[i] = 0.0;
        }
    }
    state.integral = s.integral;
    s
}

/// The three thrusters under the guidance rule (a torpedo's): surge speed, depth through
/// pitch, course.
fn thruster_guidance(
    input: &ControlInput<'_>,
    guidance: &GuidanceConfig,
    state: &mut ControllerState,
    s: &mut Surface,
    k: &Rates,
) {
    let (eta, nu, r) = (input.eta, input.nu, input.reference);
    let (att, pdot, thdot) = (&k.att, k.pdot, k.thdot);
    // Guidance: velocity command toward the moving reference.
    let g = guidance;
    let VelocityCommand {
        speed,
        course,
        course_rate,
        speed_rate: u_d_dot,
        ..
    } = velocity_command(r, eta, g);
    let e_course = wrap(eta[5] - course);
    // Surge speed: the command's projection on the heading (slow down when misaligned).
    let u_d = speed * e_course.cos().max(0.0);
    // Depth through pitch, as a torpedo flies: the heave thruster acts at the body origin,
    // so it steers pitch only through the heave velocity it sets (the Munk and fin
    // moments grow with u·w). Depth error → desired pitch → desired pitch moment →
    // desired heave velocity w_d; the heave slot tracks w_d.
    let theta_d = depth_pitch(input, g, state, pdot, 0.0);
    let moment = -g.pitch_gain * wrap(eta[4] - theta_d) - g.pitch_rate_gain * nu[4];
    let m_w = pitch_moment_per_heave(input.model, nu[0], att);
    let w_d = if m_w.abs() > 0.5 {
        (moment / m_w).clamp(-g.max_heave, g.max_heave)
    } else {
        0.0
    };
    s.eps = [
        nu[0] - u_d,
        0.0,
        nu[2] - w_d,
        0.0,
        wrap(eta[4] - theta_d),
        e_course,
    ];
    s.eps_dot = [0.0, 0.0, 0.0, 0.0, thdot[1], thdot[2] - course_rate];
    s.ddot_d = [u_d_dot, 0.0, 0.0, 0.0, 0.0, 0.0];
    s.active = [true, false, true, false, false, true];
    // Slot coordinates ≈ body coordinates (surge speed, heave, yaw) at small roll/pitch.
    for i in 0..6 {
        s.to_body[i][i] = 1.0;
        s.from_body[i][i] = 1.0;
        s.accel_map[i][i] = 1.0;
    }
}

/// Wrench mode (and the force-allocated thrusters before their mask): the slots are η itself,
/// mapped to the body by J = diag(R, T).
fn pose_tracking(input: &ControlInput<'_>, s: &mut Surface, k: &Rates) {
    let (eta, r) = (input.eta, input.reference);
    let (rot, v, w, pdot, thdot, tmat) = (&k.rot, k.v, k.w, k.pdot, k.thdot, k.tmat);
    let (ctheta, ttheta) = (k.ctheta, k.ttheta);
    let (sphi, cphi, sth) = (k.att.sphi, k.att.cphi, k.att.stheta);
    for i in 0..3 {
        s.eps[i] = eta[i] - r.eta[i];
        s.eps_dot[i] = pdot[i] - r.eta_dot[i];
        s.eps[i + 3] = wrap(eta[i + 3] - r.eta[i + 3]);
        s.eps_dot[i + 3] = thdot[i] - r.eta_dot[i + 3];
    }
    // J = diag(R, T); J^T maps generalised forces to the body wrench.
    for i in 0..3 {
        for j in 0..3 {
            s.to_body[i][j] = rot[(j, i)];
            s.from_body[i][j] = rot[(i, j)];
            s.accel_map[i][j] = rot[(j, i)];
            s.to_body[i + 3][j + 3] = tmat[j][i];
            s.from_body[i + 3][j + 3] = tmat[i][j];
        }
    }
    // T⁻¹
    let tinv = [
        [1.0, 0.0, -sth],
        [0.0, cphi, ctheta * sphi],
        [0.0, -sphi, ctheta * cphi],
    ];
    for i in 0..3 {
        for j in 0..3 {
            s.accel_map[i + 3][j + 3] = tinv[i][j];
        }
    }
    // −J⁻¹ J̇ ν: linear −ω × v; angular −T⁻¹ Ṫ ω.
    let wxv = [
        w[1] * v[2] - w[2] * v[1],
        w[2] * v[0] - w[0] * v[2],
        w[0] * v[1] - w[1] * v[0],
    ];
    let (phid, thd) = (thdot[0], thdot[1]);
    let c2 = ctheta * ctheta;
    let dt_dphi = [
        [0.0, cphi * ttheta, -sphi * ttheta],
        [0.0, -sphi, -cphi],
        [0.0, cphi / ctheta, -sphi / ctheta],
    ];
    let dt_dth = [
        [0.0, sphi / c2, cphi / c2],
        [0.0, 0.0, 0.0],
        [0.0, sphi * ttheta / ctheta, cphi * ttheta / ctheta],
    ];
    let mut tdot_w = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            tdot_w[i] += (phid * dt_dphi[i][j] + thd * dt_dth[i][j]) * w[j];
        }
    }
    for i in 0..3 {
        s.accel_bias[i] = -wxv[i];
        s.accel_bias[i + 3] = -(0..3).map(|j| tinv[i][j] * tdot_w[j]).sum::<f64>();
    }
}

/// The guidance's velocity command towards the moving reference, v_c = ṗ_d + k (p_d − p)
/// capped at `max_speed`: its direction (the desired course) and speed, their rates from the
/// reference's acceleration.
struct VelocityCommand {
    /// The command itself (inertial x, y).
    vector: [f64; 2],
    speed: f64,
    course: f64,
    course_rate: f64,
    speed_rate: f64,
}

fn velocity_command(r: &super::Reference, eta: &[f64; 6], g: &GuidanceConfig) -> VelocityCommand {
    let mut vc = [0.0; 2];
    for i in 0..2 {
        vc[i] = r.eta_dot[i] + g.gain * (r.eta[i] - eta[i]);
    }
    let sp = vc[0].hypot(vc[1]);
    if sp > g.max_speed {
        vc = [vc[0] * g.max_speed / sp, vc[1] * g.max_speed / sp];
    }
    let speed = vc[0].hypot(vc[1]);
    let (course, course_rate) = if speed > 0.05 {
        let (ax, ay) = (r.eta_ddot[0], r.eta_ddot[1]);
        (
            vc[1].atan2(vc[0]),
            (vc[0] * ay - vc[1] * ax) / (speed * speed),
        )
    } else {
        (r.eta[5], r.eta_dot[5])
    };
    let speed_rate = if speed > 0.05 {
        (vc[0] * r.eta_ddot[0] + vc[1] * r.eta_ddot[1]) / speed
    } else {
        0.0
    };
    VelocityCommand {
        vector: vc,
        speed,
        course,
        course_rate,
        speed_rate,
    }
}

/// Depth through pitch: the desired pitch from the feed-forward of the reference's depth rate
/// and a PID on the depth error, its integral clamped to the pitch it may ask for (anti-windup).
fn depth_pitch(
    input: &ControlInput<'_>,
    g: &GuidanceConfig,
    state: &mut ControllerState,
    pdot: [f64; 3],
    water_z: f64,
) -> f64 {
    let (eta, nu, r) = (input.eta, input.nu, input.reference);
    let u_ref = nu[0].abs().max(0.3);
    let theta_ff = (-(r.eta_dot[2] - water_z) / u_ref).clamp(-0.5, 0.5).asin();
    let z_e = eta[2] - r.eta[2];
    let z_e_dot = pdot[2] - r.eta_dot[2];
    let lim = g.max_pitch / g.depth_integral_gain.max(1e-12);
    state.depth_integral = (state.depth_integral + z_e * input.dt).clamp(-lim, lim);
    (theta_ff
        + g.depth_gain * z_e
        + g.depth_rate_gain * z_e_dot
        + g.depth_integral_gain * state.depth_integral)
        .clamp(-g.max_pitch, g.max_pitch)
}

/// The guidance of the real LAUV (propeller and fins; docs/control.md): a velocity command
/// towards the moving slot gives the velocity over ground; the depth error gives a pitch. The
/// hull moves through the water along its heading, so the heading and speed are those of the
/// velocity through the water: with `current = "measured"` the command less the current
/// measured where the vehicle is (a DVL's bottom track against its water track); with
/// `"crab"` the course less the crab angle the DVL's ground velocity shows, low-passed. The
/// slots: surge speed through the water (0), pitch (4), heading (5).
fn finned_guidance(
    input: &ControlInput<'_>,
    g: &GuidanceConfig,
    state: &mut ControllerState,
    s: &mut Surface,
    pdot: [f64; 3],
    thdot: [f64; 3],
) {
    let (eta, nu, r) = (input.eta, input.nu, input.reference);
    let cmd = velocity_command(r, eta, g);
    let measured = match g.current {
        CurrentSource::Measured => input.current,
        CurrentSource::Crab => None,
    };
    // The low-passed angle between the heading and the velocity `rel` (body axes): over ground
    // without a current measurement (the crab angle), through the water with one (the hull's
    // sideslip in turns and under side forces). Unfiltered it would feed the turn's own
    // sideslip back into the heading.
    let mut slip = |rel: [f64; 2]| {
        let sp = rel[0].hypot(rel[1]);
        let measured = if sp > 0.2 {
            rel[1].atan2(rel[0]).clamp(-g.max_crab, g.max_crab)
        } else {
            0.0
        };
        let alpha = (input.dt / g.crab_time_constant.max(input.dt)).min(1.0);
        state.crab += alpha * (measured - state.crab);
        state.crab
    };
    let (heading, heading_rate, speed, speed_rate, water_z) = if let Some(c) = measured {
        // Through the water: v_w = v_c − v_current; its direction (less the sideslip) is the
        // heading, its size the speed; their rates from the reference's acceleration (the
        // current's own rate is not known).
        s.water = body_current(&s.att, c);
        let beta = slip([nu[0] - s.water[0], nu[1] - s.water[1]]);
        let vw = [cmd.vector[0] - c[0], cmd.vector[1] - c[1]];
        let sp = vw[0].hypot(vw[1]);
        let (ax, ay) = (r.eta_ddot[0], r.eta_ddot[1]);
        if sp > 0.05 {
            (
                wrap(vw[1].atan2(vw[0]) - beta),
                (vw[0] * ay - vw[1] * ax) / (sp * sp),
                sp * beta.cos(),
                (vw[0] * ax + vw[1] * ay) / sp,
                c[2],
            )
        } else {
            (r.eta[5], r.eta_dot[5], sp, 0.0, c[2])
        }
    } else {
        let crab = slip([nu[0], nu[1]]);
        (
            wrap(cmd.course - crab),
            cmd.course_rate,
            cmd.speed * crab.cos(),
            cmd.speed_rate,
            0.0,
        )
    };
    let e_heading = wrap(eta[5] - heading);
    // A torpedo steers only while it moves: off course it slows to half the speed, never less.
    let u_d = speed * e_heading.cos().max(0.5);
    let theta_d = depth_pitch(input, g, state, pdot, water_z);
    s.eps = [
        nu[0] - s.water[0] - u_d,
        0.0,
        0.0,
        0.0,
        wrap(eta[4] - theta_d),
        e_heading,
    ];
    s.eps_dot = [0.0, 0.0, 0.0, 0.0, thdot[1], thdot[2] - heading_rate];
    s.ddot_d = [speed_rate, 0.0, 0.0, 0.0, 0.0, 0.0];
    s.active = [true, false, false, false, true, true];
    for i in 0..6 {
        s.to_body[i][i] = 1.0;
        s.from_body[i][i] = 1.0;
        s.accel_map[i][i] = 1.0;
    }
}

/// The fins' moment per radian of deflection of each fin at relative axial speed `u`:
/// c u|u| (r × n) for the vehicle's four fins (its `[[fins]]`, in order).
pub fn fin_moments(model: &VehicleModel, u: f64) -> [[f64; 3]; 4] {
    let q = u * u.abs();
    let mut out = [[0.0; 3]; 4];
    for (o, fin) in out.iter_mut().zip(&model.params.fins) {
        let len = fin
            .normal
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
            .max(1e-12);
        let n = fin.normal.map(|x| x / len);
        let p = fin.position;
        let c = fin.lift_constant * q;
        *o = [
            c * (p[1] * n[2] - p[2] * n[1]),
            c * (p[2] * n[0] - p[0] * n[2]),
            c * (p[0] * n[1] - p[1] * n[0]),
        ];
    }
    out
}

/// The propeller-and-fins command for a desired body wrench: the propeller gives X; the four
/// deflections are the least-norm solution of [K M N] = Σ δ_j m_j with K = 0 (no roll), at the
/// measured surge speed (at least 0.3 m/s), scaled together into the deflection limit.
pub fn allocate_fins(
    actuator: &Actuator,
    model: &VehicleModel,
    u: f64,
    tau: &[f64; 6],
) -> [f64; 6] {
    let Actuator::PropellerFins {
        max_thrust,
        max_reverse,
        max_deflection,
        ..
    } = actuator
    else {
        return allocate(actuator, tau);
    };
    let mut out = [0.0; 6];
    out[0] = tau[0].clamp(-max_reverse, *max_thrust);
    let m = fin_moments(model, u.max(0.3));
    // A Aᵀ y = b, δ = Aᵀ y (A: 3 × 4, columns m_j).
    let mut aat = nalgebra::Matrix3::zeros();
    for col in &m {
        for i in 0..3 {
            for j in 0..3 {
                aat[(i, j)] += col[i] * col[j];
            }
        }
    }
    let b = nalgebra::Vector3::new(0.0, tau[4], tau[5]);
    let Some(inv) = aat.try_inverse() else {
        return out;
    };
    let y = inv * b;
    let mut delta = [0.0; 4];
    for (d, col) in delta.iter_mut().zip(&m) {
        *d = col[0] * y[0] + col[1] * y[1] + col[2] * y[2];
    }
    let peak = delta.iter().fold(0.0f64, |a, d| a.max(d.abs()));
    let scale = if peak > *max_deflection {
        max_deflection / peak
    } else {
        1.0
    };
    for k in 0..4 {
        out[1 + k] = delta[k] * scale;
    }
    out
}

/// The command for a desired body wrench, for the actuator of `input` (fins need the vehicle's
/// geometry and speed).
pub fn allocate_input(input: &ControlInput<'_>, tau: &[f64; 6]) -> [f64; 6] {
    if input.actuator.has_fins() {
        allocate_fins(input.actuator, input.model, input.nu[0], tau)
    } else {
        allocate(input.actuator, tau)
    }
}

/// The body wrench a command gives, for the actuator of `input` (for the MPC's prediction).
pub fn command_wrench_input(input: &ControlInput<'_>, u: &[f64]) -> [f64; 6] {
    if !input.actuator.has_fins() {
        return command_wrench(input.actuator, u);
    }
    let m = fin_moments(input.model, input.nu[0].max(0.3));
    let mut w = [u[0], 0.0, 0.0, 0.0, 0.0, 0.0];
    for (j, col) in m.iter().enumerate() {
        for k in 0..3 {
            w[3 + k] += col[k] * u[1 + j];
        }
    }
    w
}

impl Surface {
    /// The model-based equivalent control τ_eq = M̂ ν̇_r + ĥ(ν, η) (eq. 19) for desired slot
    /// accelerations `slot_acc`, with ĥ the nominal Coriolis, damping and restoring terms
    /// (still water: the controller does not know the current).
    pub fn equivalent(&self, model: &VehicleModel, nu: &[f64; 6], slot_acc: &[f64; 6]) -> [f64; 6] {
        let mut a = matvec(&self.accel_map, slot_acc);
        for i in 0..6 {
            a[i] += self.accel_bias[i];
        }
        let bias = if self.water == [0.0; 3] {
            model.bias(nu, &self.att)
        } else {
            model.bias_in_current(nu, &self.water, &self.att)
        };
        let mut tau = [0.0; 6];
        for i in 0..6 {
            tau[i] = (0..6).map(|j| model.m_total[(i, j)] * a[j]).sum::<f64>() + bias[i];
        }
        tau
    }

    /// Body wrench of generalised forces `f` in slot coordinates (inactive slots ignored).
    pub fn wrench(&self, f: &[f64; 6]) -> [f64; 6] {
        let mut g = *f;
        for i in 0..6 {
            if !self.active[i] {
                g[i] = 0.0;
            }
        }
        matvec(&self.to_body, &g)
    }
}

/// Turn a desired body wrench into the action-space command: clip it (wrench mode), or solve
/// the three-thruster allocation exactly for surge, heave and yaw and clip the thrusts.
pub fn allocate(actuator: &Actuator, tau: &[f64; 6]) -> [f64; 6] {
    let mut out = [0.0; 6];
    match actuator {
        Actuator::Wrench { limit } => {
            for i in 0..6 {
                out[i] = tau[i].clamp(-limit[i], limit[i]);
            }
        }
        Actuator::Thrusters {
            b,
            max,
            allocation: Allocation::Force,
            ..
        } => {
            // [X; Y] = [[b00 b01]; [b10 b11]] [u1; u2], Z = b22 u3: the translational rows of
            // B_t, invertible for K1, K2 < 1.
            let (a, bb, c, d) = (b[0][0], b[0][1], b[1][0], b[1][1]);
            let det = a * d - bb * c;
            let (x, y) = (tau[0], tau[1]);
            let (mut u1, mut u2) = ((d * x - bb * y) / det, (-c * x + a * y) / det);
            // Keep the horizontal force's direction when a thruster saturates.
            let peak = u1.abs().max(u2.abs());
            if peak > *max {
                u1 *= max / peak;
                u2 *= max / peak;
            }
            out[0] = u1;
            out[1] = u2;
            out[2] = (tau[2] / b[2][2]).clamp(-max, *max);
        }
        Actuator::Thrusters { b, max, .. } => {
            // [X; N] = [[b00 b01]; [b50 b51]] [u1; u2], Z = b22 u3.
            let (a, bb, c, d) = (b[0][0], b[0][1], b[5][0], b[5][1]);
            let det = a * d - bb * c;
            let (x, n) = (tau[0], tau[5]);
            let (mut u1, mut u2) = ((d * x - bb * n) / det, (-c * x + a * n) / det);
            // Keep the yaw moment when a thruster saturates: scale both together.
            let peak = u1.abs().max(u2.abs());
            if peak > *max {
                u1 *= max / peak;
                u2 *= max / peak;
            }
            out[0] = u1;
            out[1] = u2;
            out[2] = (tau[2] / b[2][2]).clamp(-max, *max);
        }
        Actuator::PropellerFins {
            max_thrust,
            max_reverse,
            ..
        } => {
            // The fins need the vehicle's geometry and speed: `allocate_fins`.
            out[0] = tau[0].clamp(-max_reverse, *max_thrust);
        }
    }
    out
}

/// The action-space command as a body wrench (for MPC prediction): B u, or u itself.
pub fn command_wrench(actuator: &Actuator, u: &[f64]) -> [f64; 6] {
    match actuator {
        Actuator::Wrench { .. } => {
            let mut t = [0.0; 6];
            t.copy_from_slice(&u[..6]);
            t
        }
        Actuator::Thrusters { .. } => actuator.thrust_to_wrench(&[u[0], u[1], u[2]]),
        // The fins' part needs the vehicle's speed: `command_wrench_input`.
        Actuator::PropellerFins { .. } => [u[0], 0.0, 0.0, 0.0, 0.0, 0.0],
    }
}
