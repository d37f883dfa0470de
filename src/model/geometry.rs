//! The model's two directions: the cable's `r(α, β)` with its derivatives, and the thrust axis `R e3`.
//!
//! docs/model.md §1–§2: `r(α, β) = [sα cβ, sβ, −cα cβ]` points from the vehicle's centre of
//! mass along the cable, and the thrust acts along the body z axis `R e3` of `R = Rz(ψ) Ry(θ)
//! Rx(φ)`. The plants (the rigid rod's tension, the chains) and the nonlinear law all take them
//! from here.

use nalgebra::Vector3;

use super::sin_cos;

/// The cable direction `r(α, β)` and its first and second partial derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CableDirection {
    /// `r`.
    pub r: Vector3<f64>,
    /// `∂r/∂α`.
    pub ra: Vector3<f64>,
    /// `∂r/∂β`.
    pub rb: Vector3<f64>,
    /// `r_αα α̇² + 2 r_αβ α̇ β̇ + r_ββ β̇²`: the part of `r̈` that the angular accelerations do
    /// not carry.
    pub curvature: Vector3<f64>,
}

impl CableDirection {
    /// At the angles `alpha`, `beta` moving at `alpha_d`, `beta_d`.
    pub fn new(alpha: f64, beta: f64, alpha_d: f64, beta_d: f64) -> Self {
        let (sa, ca) = sin_cos(alpha);
        let (sb, cb) = sin_cos(beta);
        let r = Vector3::new(sa * cb, sb, -ca * cb);
        let (ra, rb) = partials(sa, ca, sb, cb);
        let raa = Vector3::new(-sa * cb, 0.0, ca * cb);
        let rab = Vector3::new(-ca * sb, 0.0, -sa * sb);
        let rbb = Vector3::new(-sa * cb, -sb, ca * cb);
        let curvature = raa * (alpha_d * alpha_d) + rab * (2.0 * alpha_d * beta_d) + rbb * (beta_d * beta_d);
        Self { r, ra, rb, curvature }
    }

    /// `ṙ = r_α α̇ + r_β β̇`.
    pub fn rate(&self, alpha_d: f64, beta_d: f64) -> Vector3<f64> {
        self.ra * alpha_d + self.rb * beta_d
    }
}

/// `∂r/∂α` and `∂r/∂β` at `alpha`, `beta`: the part of [`CableDirection`] that the external
/// forces' terms need (a force `F` on the payload enters the swing equations as `l r_α·F`,
/// `l r_β·F`), without the direction and the curvature. `cos β` is the second entry of `∂r/∂β`.
pub fn cable_partials(alpha: f64, beta: f64) -> (Vector3<f64>, Vector3<f64>) {
    let (sa, ca) = sin_cos(alpha);
    let (sb, cb) = sin_cos(beta);
    partials(sa, ca, sb, cb)
}

fn partials(sa: f64, ca: f64, sb: f64, cb: f64) -> (Vector3<f64>, Vector3<f64>) {
    (Vector3::new(ca * cb, 0.0, sa * cb), Vector3::new(-sa * sb, cb, ca * sb))
}

/// The thrust axis `R e3` (unit, inertial) at the attitude `ψ, θ, φ`.
pub fn thrust_axis(psi: f64, theta: f64, phi: f64) -> Vector3<f64> {
    let (sp, cp) = sin_cos(psi);
    let (st, ct) = sin_cos(theta);
    let (sf, cf) = sin_cos(phi);
    Vector3::new(cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derivatives_are_the_direction_s_own() {
        // Central differences of r against ∂r/∂α, ∂r/∂β, and of r along a path against ṙ and
        // the curvature term of r̈.
        let (a, b, ad, bd, h) = (0.3, -0.2, 0.7, -0.4, 1e-5);
        let c = CableDirection::new(a, b, ad, bd);
        let at = |a: f64, b: f64| CableDirection::new(a, b, 0.0, 0.0).r;
        assert!((c.r.norm() - 1.0).abs() < 1e-15);
        assert!((c.ra - (at(a + h, b) - at(a - h, b)) / (2.0 * h)).amax() < 1e-9);
        assert!((c.rb - (at(a, b + h) - at(a, b - h)) / (2.0 * h)).amax() < 1e-9);
        let path = |t: f64| at(a + ad * t, b + bd * t);
        assert!((c.rate(ad, bd) - (path(h) - path(-h)) / (2.0 * h)).amax() < 1e-9);
        let rdd = (path(1e-4) - 2.0 * path(0.0) + path(-1e-4)) / 1e-8;
        assert!((c.curvature - rdd).amax() < 1e-6, "{} vs {rdd}", c.curvature);
    }

    #[test]
    fn the_thrust_axis_is_body_z() {
        assert_eq!(thrust_axis(0.0, 0.0, 0.0), Vector3::z());
        // Pitch θ tilts it towards +x, roll φ towards −y, yaw turns the tilt.
        assert!((thrust_axis(0.0, 0.1, 0.0) - Vector3::new(0.1f64.sin(), 0.0, 0.1f64.cos())).amax() < 1e-15);
        assert!((thrust_axis(0.0, 0.0, 0.1) - Vector3::new(0.0, -0.1f64.sin(), 0.1f64.cos())).amax() < 1e-15);
        let turned = thrust_axis(std::f64::consts::FRAC_PI_2, 0.1, 0.0);
        assert!((turned - Vector3::new(0.0, 0.1f64.sin(), 0.1f64.cos())).amax() < 1e-15);
        assert!((thrust_axis(0.3, -0.2, 0.5).norm() - 1.0).abs() < 1e-15);
    }
}
