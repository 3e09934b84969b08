//! The flow of `flow.rs` for lanes: every lane a position and a time of its own.

use super::lanes::{L, M};
use super::math::{exp, sin_cos};
use crate::flow::{Field, Flow};

/// The time-dependent part of the field per lane.
#[derive(Debug, Clone, Copy)]
pub struct LaneClock<const N: usize> {
    pub t: L<N>,
    pub b: L<N>,
    pub shift: L<N>,
}

/// The field's clock at times `t`.
#[inline(always)]
pub fn clock<const N: usize>(flow: &Flow, t: L<N>) -> LaneClock<N> {
    match &flow.field {
        Field::Jet(j) => {
            let tp = t * j.inv_t;
            let (_, c) = sin_cos(tp * j.omega + j.theta);
            LaneClock {
                t,
                b: c * j.e + j.b0,
                shift: tp * j.c,
            }
        }
        _ => LaneClock {
            t,
            b: L::ZERO,
            shift: L::ZERO,
        },
    }
}

/// Depth-layer factor at depths `z`.
#[inline(always)]
fn layer_factor<const N: usize>(flow: &Flow, z: L<N>) -> L<N> {
    let n = flow.layer_factors.len();
    if n == 0 {
        return L::ONE;
    }
    let rr = (z - flow.z_min) / flow.layer_depth;
    let r = rr.max(L::ZERO).floor();
    let mut f = L::splat(flow.layer_factors[n - 1]);
    for i in (0..n - 1).rev() {
        f = r
            .le(L::splat(i as f64))
            .select(L::splat(flow.layer_factors[i]), f);
    }
    if flow.transition_half > 0.0 {
        // `Flow::layer_factor`'s smoothstep across each boundary, the same operations.
        let half = L::splat(flow.transition_half);
        let nearest = (rr.max(L::ZERO) + L::splat(0.5)).floor();
        for b in 1..n {
            let bl = L::splat(b as f64);
            let inside = nearest.eq_lanes(bl).and((rr - bl).abs().lt(half));
            if !inside.any() {
                continue;
            }
            let u = (rr - bl + half) * L::splat(flow.transition_inv);
            let s = u * u * (L::splat(3.0) - u * L::splat(2.0));
            let (above, below) = (flow.layer_factors[b - 1], flow.layer_factors[b]);
            let blend = L::splat(above) + L::splat(below - above) * s;
            f = inside.select(blend, f);
        }
    }
    f
}

/// Inertial water velocity at positions `p`, clocks `c`, Gauss–Markov states `gm`, times the
/// per-lane episode scale.
#[inline(always)]
pub fn velocity<const N: usize>(
    flow: &Flow,
    p: [L<N>; 3],
    c: &LaneClock<N>,
    gm: &[L<N>; 4],
    scale: L<N>,
    cells: &mut [crate::grid::CellCache],
) -> [L<N>; 3] {
    let base: [L<N>; 3] = match &flow.field {
        Field::None => return [L::ZERO; 3],
        Field::Uniform {
            before,
            change_time,
            after,
        } => {
            let late: M<N> = c.t.ge(L::splat(*change_time));
            let mut v = [L::ZERO; 3];
            for k in 0..3 {
                v[k] = late.select(L::splat(after[k]), L::splat(before[k]));
            }
            v
        }
        Field::GaussMarkov { .. } => [gm[0], gm[1], gm[2]],
        // Each lane finds its 16 nodes and gathers their values; the blend then runs on the
        // lanes together — `grid::blend`, the scalar sampler's own operations (the same bits).
        Field::Gridded(g) => {
            let mut vals = [[L::ZERO; 3]; 16];
            let mut weights = [L::ZERO; 4];
            for i in 0..N {
                let w = [gm[0].0[i], gm[1].0[i], gm[2].0[i], gm[3].0[i]];
                let q = [p[0].0[i], p[1].0[i], p[2].0[i]];
                let wt = g.gather_cached(&mut cells[i], q, c.t.0[i], &w);
                let node = &cells[i].vals;
                for k in 0..16 {
                    for j in 0..3 {
                        vals[k][j].0[i] = node[k][j];
                    }
                }
                for j in 0..4 {
                    weights[j].0[i] = wt[j];
                }
            }
            crate::grid::blend(&vals, weights)
        }
        Field::Jet(j) => {
            let (mut x, mut y) = (p[0], p[1]);
            if j.raster > 0.0 {
                x = (((x - flow.x_min) / j.raster).floor() + 0.5) * j.raster + flow.x_min;
                y = (((y - flow.y_min) / j.raster).floor() + 0.5) * j.raster + flow.y_min;
            }
            let xp = (x - j.x0) * j.inv_l;
            let yp = (y - j.y0) * j.inv_l;
            let k = j.k;
            let b = c.b;
            let (s, co) = sin_cos((xp - c.shift) * k);
            let q2 = b * b * s * s * (k * k) + 1.0;
            let q = q2.sqrt();
            let a = (yp - b * co) / q;
            let e = exp(a.abs() * -2.0);
            let d = e + 1.0;
            let sech2 = e * 4.0 / (d * d);
            let u = sech2 / q;
            let v = -sech2 * (b * s * k / q - a * b * b * s * co * (k * k * k) / q2);
            [u * j.speed_scale, v * j.speed_scale, L::ZERO]
        }
    };
    let f = layer_factor(flow, p[2]) * scale;
    [base[0] * f, base[1] * f, base[2] * f]
}

/// Are positions `a` and `b` in the same raster cell (and depth layer) in every lane? False
/// for a continuous field.
#[inline(always)]
pub fn same_cells<const N: usize>(flow: &Flow, a: &[L<N>; 3], b: &[L<N>; 3]) -> bool {
    let Field::Jet(j) = &flow.field else {
        return false;
    };
    if j.raster <= 0.0 {
        return false;
    }
    let cell = |x: L<N>, lo: f64| ((x - lo) / j.raster).floor();
    let layer = |z: L<N>| ((z - flow.z_min) / flow.layer_depth).max(L::ZERO).floor();
    let n = flow.layer_factors.len().max(1) as f64 - 1.0;
    cell(a[0], flow.x_min)
        .eq_lanes(cell(b[0], flow.x_min))
        .all()
        && cell(a[1], flow.y_min)
            .eq_lanes(cell(b[1], flow.y_min))
            .all()
        && layer(a[2])
            .min(L::splat(n))
            .eq_lanes(layer(b[2]).min(L::splat(n)))
            .all()
}
