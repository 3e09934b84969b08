//! Euler-angle kinematics (zyx convention): η̇ = J(η) ν.

use nalgebra::{Matrix3, Vector3};

/// |cos θ| below this is treated as the pitch singularity (θ within 0.1° of ±90°).
pub const PITCH_SINGULARITY_COS: f64 = 1.745e-3;

/// Sines and cosines of the three Euler angles, computed once per evaluation.
#[derive(Debug, Clone, Copy)]
pub struct Attitude {
    pub sphi: f64,
    pub cphi: f64,
    pub stheta: f64,
    pub ctheta: f64,
    pub spsi: f64,
    pub cpsi: f64,
}

impl Attitude {
    pub fn new(phi: f64, theta: f64, psi: f64) -> Self {
        let (sphi, cphi) = phi.sin_cos();
        let (stheta, ctheta) = theta.sin_cos();
        let (spsi, cpsi) = psi.sin_cos();
        Self {
            sphi,
            cphi,
            stheta,
            ctheta,
            spsi,
            cpsi,
        }
    }

    /// True when the angular-velocity transformation T(Θ) is (numerically) undefined.
    pub fn is_singular(&self) -> bool {
        self.ctheta.abs() < PITCH_SINGULARITY_COS
    }

    /// Rotation body → inertial, R = Rz(ψ) Ry(θ) Rx(φ).
    pub fn rotation(&self) -> Matrix3<f64> {
        let Self {
            sphi,
            cphi,
            stheta,
            ctheta,
            spsi,
            cpsi,
        } = *self;
        Matrix3::new(
            cpsi * ctheta,
            -spsi * cphi + cpsi * stheta * sphi,
            spsi * sphi + cpsi * cphi * stheta,
            spsi * ctheta,
            cpsi * cphi + sphi * stheta * spsi,
            -cpsi * sphi + stheta * spsi * cphi,
            -stheta,
            ctheta * sphi,
            ctheta * cphi,
        )
    }

    /// Euler-angle rates Θ̇ = T(Θ) ω. Call only when not singular.
    pub fn euler_rates(&self, w: &Vector3<f64>) -> Vector3<f64> {
        let ttheta = self.stheta / self.ctheta;
        let (p, q, r) = (w.x, w.y, w.z);
        Vector3::new(
            p + (self.sphi * q + self.cphi * r) * ttheta,
            self.cphi * q - self.sphi * r,
            (self.sphi * q + self.cphi * r) / self.ctheta,
        )
    }
}

/// Skew-symmetric matrix S(a) with S(a) b = a × b.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Wrap an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut x = a % std::f64::consts::TAU;
    if x > std::f64::consts::PI {
        x -= std::f64::consts::TAU;
    } else if x <= -std::f64::consts::PI {
        x += std::f64::consts::TAU;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn rotation_is_orthonormal_with_unit_determinant() {
        let att = Attitude::new(0.3, -0.7, 2.1);
        let r = att.rotation();
        assert_relative_eq!(r * r.transpose(), Matrix3::identity(), epsilon = 1e-14);
        assert_relative_eq!(r.determinant(), 1.0, epsilon = 1e-14);
    }

    #[test]
    fn pure_yaw_rotates_forward_axis() {
        let att = Attitude::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let v = att.rotation() * Vector3::new(1.0, 0.0, 0.0);
        assert_relative_eq!(v, Vector3::new(0.0, 1.0, 0.0), epsilon = 1e-15);
    }

    #[test]
    fn singularity_detected_near_ninety_degrees() {
        assert!(Attitude::new(0.0, std::f64::consts::FRAC_PI_2, 0.0).is_singular());
        assert!(!Attitude::new(0.0, 1.5, 0.0).is_singular());
    }
}
