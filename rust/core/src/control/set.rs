//! The controller laws of a scenario: one shared instance of each analytic kind, built from
//! the `[controller]` gains.

use super::gains::ControllerConfig;
use super::{Controller, ControllerKind, mpc, pid, smc};

/// The controller laws of a scenario, one shared instance per kind.
#[derive(Debug, Clone)]
pub struct ControllerSet {
    pub adaptive: smc::AdaptiveSmc,
    pub adaptive_mpc: mpc::MpcShell,
    pub traditional: smc::TraditionalSmc,
    pub pid: pid::Pid,
}

impl ControllerSet {
    pub fn new(cfg: &ControllerConfig) -> Self {
        Self {
            adaptive: smc::AdaptiveSmc::new(cfg.smc.clone(), cfg.guidance.clone()),
            adaptive_mpc: mpc::MpcShell::new(
                smc::AdaptiveSmc::new(cfg.smc.clone(), cfg.guidance.clone()),
                cfg.mpc.clone(),
            ),
            traditional: smc::TraditionalSmc::new(cfg.traditional.clone(), cfg.guidance.clone()),
            pid: pid::Pid::new(
                cfg.pid.clone(),
                cfg.guidance.clone(),
                cfg.smc.integral_limit,
            ),
        }
    }

    /// The law for a kind (`None` for external).
    pub fn get(&self, kind: ControllerKind) -> Option<&dyn Controller> {
        match kind {
            ControllerKind::AdaptiveSmc => Some(&self.adaptive),
            ControllerKind::AdaptiveSmcMpc => Some(&self.adaptive_mpc),
            ControllerKind::TraditionalSmc => Some(&self.traditional),
            ControllerKind::Pid => Some(&self.pid),
            ControllerKind::External => None,
        }
    }
}
