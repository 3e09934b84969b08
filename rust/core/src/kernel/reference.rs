//! The scalar reference physics: one env at a time by the scalar model (`vehicle.rs`) and a
//! classical RK4 — the readable specification the lane kernel is checked against
//! (`kernel = "reference"` runs it).

use nalgebra::Vector3;

use crate::data::EnvState;
use crate::flow::FlowClock;
use crate::kinematics::Attitude;
use crate::limits;
use crate::scenario::Scenario;
use crate::state::{Status, VehicleState};
use crate::vehicle::VehicleModel;

/// Step 2, the readable specification: the physics of one env by the scalar model
/// (`vehicle.rs`, `rk4` below), the disturbance summed from its sines at every stage.
pub fn reference_physics(sc: &Scenario, env: &mut EnvState, vehicles: &mut [VehicleState]) {
    let dt = sc.physics_dt();
    let na = sc.actuator.action_dim();
    let dist_len = sc.disturbance.as_ref().map_or(0, |d| 9 * d.components);
    for _ in 0..sc.substeps {
        let t = env.step as f64 * dt;
        let clocks = [
            sc.flow.clock(t),
            sc.flow.clock(t + 0.5 * dt),
            sc.flow.clock(t + dt),
        ];
        env.scratch.copy_from_slice(vehicles);
        for (i, v) in env.scratch.iter_mut().enumerate() {
            let command = &env.commands[i * na..(i + 1) * na];
            v.tau = sc.actuator.apply(command, &mut v.thrust, dt);
            sc.actuator.move_fins(command, &mut v.fins, dt);
            let dist = sc.disturbance.as_ref().map(|d| {
                let s = &env.disturbance[i * dist_len..(i + 1) * dist_len];
                [d.force(s, t), d.force(s, t + 0.5 * dt), d.force(s, t + dt)]
            });
            if let Err(status) = rk4(
                &sc.models[i],
                sc,
                v,
                &clocks,
                dt,
                &env.flow_state,
                env.episode.flow_scale,
                dist,
            ) {
                env.status = status;
                env.failed_vehicle = Some(i);
                return;
            }
        }
        vehicles.copy_from_slice(&env.scratch);
        env.step += 1;
        if sc.flow.is_stochastic() {
            sc.flow.gm_advance(&mut env.flow_state, dt, &mut env.rng);
        }
    }
}

type Deriv = ([f64; 6], [f64; 6]);

/// State derivative (η̇, ν̇) of one vehicle, given the inertial water velocity `vc` at its
/// position.
#[inline]
pub fn derivative(
    model: &VehicleModel,
    eta: &[f64; 6],
    nu: &[f64; 6],
    tau: &[f64; 6],
    vc: [f64; 3],
    dist: [f64; 3],
    free_surface: bool,
    fins: Option<&[f64; 4]>,
) -> Result<Deriv, Status> {
    let att = Attitude::new(eta[3], eta[4], eta[5]);
    if att.is_singular() {
        return Err(Status::PitchSingularity);
    }
    let r = att.rotation();
    let rt = r.transpose();
    let nu_c1: [f64; 3] = (rt * Vector3::from(vc)).into();
    let mut tau_total = *tau;
    if dist != [0.0; 3] {
        let d_body = rt * Vector3::from(dist);
        tau_total[0] += d_body.x;
        tau_total[1] += d_body.y;
        tau_total[2] += d_body.z;
    }
    let submerged = if free_surface {
        model.submerged_fraction(eta[2])
    } else {
        1.0
    };
    let nudot = model.acceleration_with_fins(nu, &nu_c1, &tau_total, &att, submerged, fins);
    let pdot = r * Vector3::new(nu[0], nu[1], nu[2]);
    let edot = att.euler_rates(&Vector3::new(nu[3], nu[4], nu[5]));
    Ok(([pdot.x, pdot.y, pdot.z, edot.x, edot.y, edot.z], nudot))
}

/// One classical RK4 step of one vehicle, in place. `clocks` and `dist` hold the flow's time
/// part and the disturbance force at t, t + dt/2 and t + dt.
fn rk4(
    model: &VehicleModel,
    sc: &Scenario,
    v: &mut VehicleState,
    clocks: &[FlowClock; 3],
    dt: f64,
    gm: &crate::flow::FlowState,
    flow_scale: f64,
    dist: Option<[[f64; 3]; 3]>,
) -> Result<(), Status> {
    let d = dist.unwrap_or([[0.0; 3]; 3]);
    let add = |x: &[f64; 6], k: &[f64; 6], h: f64| {
        let mut out = *x;
        for i in 0..6 {
            out[i] += h * k[i];
        }
        out
    };
    let (eta, nu, tau) = (v.eta, v.nu, v.tau);
    let flow = &sc.flow;
    let pos = |e: &[f64; 6]| [e[0], e[1], e[2]];
    let flow_at = |p: [f64; 3], c: &FlowClock| {
        let v = flow.velocity_at(p, c, gm);
        [v[0] * flow_scale, v[1] * flow_scale, v[2] * flow_scale]
    };
    let h = 0.5 * dt;
    let fs = sc.config.workspace.free_surface;
    let fins = sc.actuator.has_fins().then_some(&v.fins);
    let (e1, n1) = derivative(
        model,
        &eta,
        &nu,
        &tau,
        flow_at(pos(&eta), &clocks[0]),
        d[0],
        fs,
        fins,
    )?;
    let eta2 = add(&eta, &e1, h);
    let vc2 = flow_at(pos(&eta2), &clocks[1]);
    let (e2, n2) = derivative(model, &eta2, &add(&nu, &n1, h), &tau, vc2, d[1], fs, fins)?;
    let eta3 = add(&eta, &e2, h);
    // Stages 2 and 3 share their time; in a rasterised field they usually share the cell too.
    let cell2 = flow.raster_cell(pos(&eta2));
    let vc3 = if cell2.is_some() && cell2 == flow.raster_cell(pos(&eta3)) {
        vc2
    } else {
        flow_at(pos(&eta3), &clocks[1])
    };
    let (e3, n3) = derivative(model, &eta3, &add(&nu, &n2, h), &tau, vc3, d[1], fs, fins)?;
    let eta4 = add(&eta, &e3, dt);
    let vc4 = flow_at(pos(&eta4), &clocks[2]);
    let (e4, n4) = derivative(model, &eta4, &add(&nu, &n3, dt), &tau, vc4, d[2], fs, fins)?;
    let w = dt / 6.0;
    let mut new_eta = eta;
    let mut new_nu = nu;
    for i in 0..6 {
        new_eta[i] += w * (e1[i] + 2.0 * e2[i] + 2.0 * e3[i] + e4[i]);
        new_nu[i] += w * (n1[i] + 2.0 * n2[i] + 2.0 * n3[i] + n4[i]);
    }
    if new_eta
        .iter()
        .chain(&new_nu)
        .any(|x| !limits::within(*x, limits::DIVERGED))
    {
        return Err(Status::NonFinite);
    }
    if Attitude::new(new_eta[3], new_eta[4], new_eta[5]).is_singular() {
        return Err(Status::PitchSingularity);
    }
    v.eta = new_eta;
    v.nu = new_nu;
    Ok(())
}
