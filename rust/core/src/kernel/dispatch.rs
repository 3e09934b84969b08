//! Which instruction set steps the lanes, chosen at run time (pulp): AVX-512 (8 lanes), AVX2
//! (4 lanes) or the baseline (SSE2 on x86-64, 4 lanes). Every path computes every lane with the
//! same operations in the same order, so they give the same bits (tested by forcing each).

use super::batch::{LaneModel, physics};
use super::reference::reference_physics;
use crate::data::EnvState;
use crate::scenario::Scenario;
use crate::state::{Status, VehicleState};

/// The physics path of a world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The best this CPU has.
    Auto,
    /// Baseline instructions (no AVX).
    Scalar,
    Avx2,
    Avx512,
    /// The scalar model, env by env (`vehicle.rs`): the readable specification the lane
    /// kernel is checked against. Slower, and not bit-identical to the lane kernel (its
    /// trigonometry is libm's, and it sums the disturbance's sines directly).
    Reference,
}

impl Kernel {
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "auto" => Self::Auto,
            "scalar" => Self::Scalar,
            "avx2" => Self::Avx2,
            "avx512" => Self::Avx512,
            "reference" => Self::Reference,
            _ => return None,
        })
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Scalar => "scalar",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
            Self::Reference => "reference",
        }
    }
    /// Can this CPU run the path?
    pub fn available(self) -> bool {
        match self {
            Self::Auto | Self::Scalar | Self::Reference => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => pulp::x86::V3::try_new().is_some(),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => pulp::x86::V4::try_new().is_some(),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2 | Self::Avx512 => false,
        }
    }
    /// The concrete path `Auto` stands for on this CPU.
    #[must_use]
    pub fn resolve(self) -> Self {
        match self {
            Self::Auto if Self::Avx512.available() => Self::Avx512,
            Self::Auto if Self::Avx2.available() => Self::Avx2,
            Self::Auto => Self::Scalar,
            k => k,
        }
    }
}

/// The lane parameters of a scenario for both lane widths.
#[derive(Debug, Clone)]
pub struct LaneModels {
    l4: LaneModel<4>,
    l8: LaneModel<8>,
}

impl LaneModels {
    pub fn new(sc: &Scenario) -> Self {
        Self {
            l4: LaneModel::new(sc),
            l8: LaneModel::new(sc),
        }
    }
}

struct Op<'a, const N: usize> {
    sc: &'a Scenario,
    model: &'a LaneModel<N>,
    envs: &'a mut [EnvState],
    vehicles: &'a mut [VehicleState],
}

impl<const N: usize> pulp::WithSimd for Op<'_, N> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        physics(self.sc, self.model, self.envs, self.vehicles);
    }
}

/// The physics of one control step for a block of envs on the (resolved) `kernel` path: the
/// lanes, or the scalar reference model env by env.
pub fn run(
    kernel: Kernel,
    sc: &Scenario,
    models: &LaneModels,
    envs: &mut [EnvState],
    vehicles: &mut [VehicleState],
) {
    let n = sc.num_vehicles();
    match kernel {
        Kernel::Reference => {
            for (e, env) in envs.iter_mut().enumerate() {
                if env.status == Status::Running {
                    reference_physics(sc, env, &mut vehicles[e * n..(e + 1) * n]);
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => {
            let simd = pulp::x86::V4::try_new().expect("checked when the path was chosen");
            // A block with at most four running vehicles (a single env) would leave most of
            // 8 lanes empty: it runs 4 wide, on AVX2 (measured faster here than 4-wide
            // AVX-512); the same bits.
            let lanes = envs.iter().filter(|e| e.status == Status::Running).count() * n;
            if lanes <= 4 {
                let simd = pulp::x86::V3::try_new().expect("AVX-512 CPUs have AVX2");
                pulp::Arch::V3(simd).dispatch(Op {
                    sc,
                    model: &models.l4,
                    envs,
                    vehicles,
                });
            } else {
                pulp::Arch::V4(simd).dispatch(Op {
                    sc,
                    model: &models.l8,
                    envs,
                    vehicles,
                });
            }
        }
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => {
            let simd = pulp::x86::V3::try_new().expect("checked when the path was chosen");
            pulp::Arch::V3(simd).dispatch(Op {
                sc,
                model: &models.l4,
                envs,
                vehicles,
            });
        }
        _ => pulp::Arch::Scalar.dispatch(Op {
            sc,
            model: &models.l4,
            envs,
            vehicles,
        }),
    }
}
