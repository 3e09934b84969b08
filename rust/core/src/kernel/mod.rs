//! The SIMD batch kernel: vehicles of many envs (or one env's vehicles) stepped in f64 lanes.
//!
//! `#[inline(always)]` is deliberate throughout: the kernel is compiled for each instruction set
//! by being inlined into pulp's `target_feature` entry points (`dispatch.rs`); a function that
//! is not inlined there is compiled for the baseline and loses the wide vectors.
#![allow(clippy::inline_always)]
pub mod batch;
pub mod dispatch;
pub mod flow;
pub mod lanes;
pub mod math;
pub mod reference;
pub mod vehicle;
