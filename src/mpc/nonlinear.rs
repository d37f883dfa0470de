//! The nonlinear comparator: a geometric payload-position law (load position → cable direction → attitude).
//!
//! The law of Sreenath, Lee & Kumar, "Geometric control and differential flatness of a quadrotor
//! UAV with a cable-suspended load" (IEEE CDC 2013), written for this project's coordinates and
//! its generalized torques; docs/model.md §7 derives it and lists where it departs from the
//! paper (the command's second derivative and the attitude command's rates are not fed forward).
//!
//! Three nested loops, each the exact inverse of the rigid-cable, point-mass dynamics one level
//! down, so that the payload position error obeys a linear second-order law when the inner
//! loops have converged:
//!
//! 1. the payload position error sets the force `A` the cable has to transmit, and so the
//!    cable direction `q_c = −A/|A|` that would transmit it;
//! 2. the cable-direction error on the sphere sets the thrust vector `f`: its part along the
//!    cable carries `A`, its part across the cable turns the cable;
//! 3. the attitude error on SO(3) between the body z axis and `f/|f|` (and the reference yaw)
//!    sets the body torques; the thrust is `f` projected on the body z axis.

use nalgebra::{Matrix3, Vector3};

use crate::model::{thrust_axis, CableDirection, Input, Params, State};

/// The law's gains as natural frequencies (rad/s) with a damping ratio. The loops are separated
/// in time scale, the outer one slowest, and the attitude loop must be well inside the sampling
/// rate (`ω_attitude · ts ≤ 0.5`, [`Gains::max_ts`]), since the law is continuous-time and its
/// input is held between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Payload-position loop (rad/s).
    pub position: f64,
    /// Cable-direction loop (rad/s).
    pub cable: f64,
    /// Attitude loop (rad/s).
    pub attitude: f64,
    /// Damping ratio of every loop.
    pub damping: f64,
}

/// The defaults: 1, 6 and 30 rad/s, damping 0.9. The cable loop is just above the hanging
/// pendulum's own frequency (√(g/l) ≈ 5.3 rad/s at the paper's 0.35 m), so the law damps the
/// swing actively rather than waiting for it. The position loop sets the trade-off the paper
/// reports: the payload's peak acceleration, and so its swing, grows with its square (at
/// 1.6 rad/s the paper scenario's swing doubles and x, y settle in 3.4 s instead of 5.1 s).
pub const DEFAULT_GAINS: Gains = Gains { position: 1.0, cable: 6.0, attitude: 30.0, damping: 0.9 };

/// The sampling time the law runs at unless one is given (s): 100 Hz, so that
/// `ω_attitude · ts = 0.3` with the default gains.
pub const DEFAULT_TS: f64 = 0.01;

/// The largest feedback acceleration the position loop commands, as a fraction of g.
pub const MAX_FEEDBACK_ACCELERATION: f64 = 0.5;

/// Largest `ω_attitude · ts` the law accepts: past it the held torque overshoots the attitude
/// within one sample.
pub const MAX_ATTITUDE_RATE_TS: f64 = 0.5;

impl Gains {
    /// The longest sampling time at which these gains can be held between samples (s).
    pub fn max_ts(&self) -> f64 {
        MAX_ATTITUDE_RATE_TS / self.attitude
    }
}

/// `R = Rz(ψ) Ry(θ) Rx(φ)` (docs/model.md §1).
fn rotation(psi: f64, theta: f64, phi: f64) -> Matrix3<f64> {
    let (sp, cp) = psi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (sf, cf) = phi.sin_cos();
    Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// `W(η)`, with `ω = W η̇` for `η̇ = [ψ̇ θ̇ φ̇]` (docs/model.md §1).
fn euler_rate_map(theta: f64, phi: f64) -> Matrix3<f64> {
    let (st, ct) = theta.sin_cos();
    let (sf, cf) = phi.sin_cos();
    Matrix3::new(-st, 0.0, 1.0, ct * sf, cf, 0.0, ct * cf, -sf, 0.0)
}

fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// The cable direction `q = r(α, β)` and its rate, from the state (docs/model.md §2).
fn cable(x: &State) -> (Vector3<f64>, Vector3<f64>) {
    let c = CableDirection::new(x[12], x[14], x[13], x[15]);
    (c.r, c.rate(x[13], x[15]))
}

/// The constant forces on the vehicle and on the payload (N) that the disturbance states `d`
/// of the Kalman filter (accelerations of the coordinates `[x y z ψ θ φ α β]`, `M⁻¹ Q` for a
/// generalized force Q) stand for. With the hover mass matrix,
/// `Q_ξ = (M+m) d_ξ + m l (d_α, d_β, 0)` is the total force, and `Q_α = m l d_x + (m l² + Ip) d_α`
/// (likewise β) is the moment of a horizontal payload force about the attachment, `l F_p`.
/// A vertical payload force cannot be told from one on the vehicle, and counts as the vehicle's.
pub fn forces(p: &Params, d: &[f64]) -> (Vector3<f64>, Vector3<f64>) {
    let (m, l) = (p.payload_mass, p.cable_length);
    let (mm, ml) = (p.total_mass(), m * l);
    let swing = m * l * l + p.ip;
    let total = Vector3::new(mm * d[0] + ml * d[6], mm * d[1] + ml * d[7], mm * d[2]);
    let payload = Vector3::new(ml * d[0] + swing * d[6], ml * d[1] + swing * d[7], 0.0) / l;
    (total - payload, payload)
}

/// The thrust vector `u1 R e3` (N) at state `x`.
pub fn thrust_vector(x: &State, u1: f64) -> Vector3<f64> {
    thrust_axis(x[6], x[8], x[10]) * u1
}

/// What the law is asked to do at a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// The vehicle position to hold (m); the payload is held where it then hangs (`l` below
    /// it without a payload force).
    pub position: Vector3<f64>,
    /// Its velocity (m/s), zero for a setpoint.
    pub velocity: Vector3<f64>,
    /// Its acceleration (m/s²), zero for a setpoint.
    pub acceleration: Vector3<f64>,
    /// The yaw to hold (rad).
    pub yaw: f64,
    /// A constant external force on the vehicle (N), cancelled (the Kalman filter's estimate;
    /// zero otherwise).
    pub vehicle_force: Vector3<f64>,
    /// A constant external force on the payload (N), cancelled likewise.
    pub payload_force: Vector3<f64>,
}

/// The input `[u1 τψ τθ τφ]` the law asks for at state `x`, with the thrust vector it implies
/// (`u1 R e3`, N). `thrust` is the thrust vector acting now ([`thrust_vector`] of the held
/// thrust), from which the cable command's rate is predicted. `None` where the law is not
/// defined: a degenerate command (no force asked for, or a thrust axis along the yaw
/// reference's heading), or an attitude at the Euler singularity.
pub fn input(p: &Params, g: &Gains, x: &State, target: &Target, thrust: &Vector3<f64>) -> Option<(Input, Vector3<f64>)> {
    let (big_m, m, l) = (p.quad_mass, p.payload_mass, p.cable_length);
    let mm = big_m + m;
    let e3 = Vector3::z();
    let (q, qd) = cable(x);
    let xi = Vector3::new(x[0], x[2], x[4]);
    let xi_d = Vector3::new(x[1], x[3], x[5]);
    // 1. Payload position: x_L = ξ + l q, held where it hangs in equilibrium when the vehicle
    // is at the target: straight down, or along its weight plus the payload force.
    let hanging = target.payload_force - e3 * (m * p.gravity);
    let q_target = hanging / hanging.norm();
    let e_x = xi + q * l - (target.position + q_target * l);
    let e_v = xi_d + qd * l - target.velocity;
    let (kx, kv) = (g.position * g.position, 2.0 * g.damping * g.position);
    let feedback = e_x * kx + e_v * kv;
    // A cable can only pull: the commanded payload acceleration is kept within half of g of
    // the target's, so that the force it asks for always points up (q_c within 27° of
    // hanging, without external forces). Near the target the law is unchanged.
    let cap = MAX_FEEDBACK_ACCELERATION * p.gravity;
    let feedback = if feedback.norm() > cap { feedback * (cap / feedback.norm()) } else { feedback };
    let accel = target.acceleration - feedback;
    // With external forces F_v on the vehicle and F_p on the payload the design is unchanged
    // for the virtual thrust f' = f + F_v − (M/m) F_p, except that the payload's equation
    // gains (M+m)/m · F_p (docs/model.md §7): that term is taken out of A here, and f is
    // recovered from f' at the end.
    let a0 = (accel + e3 * p.gravity) * mm - target.payload_force * (mm / m);
    let qd2 = qd.norm_squared();
    let a = a0 + q * (big_m * l * qd2);
    let norm = a0.norm();
    if !(norm > 1e-9 * mm * p.gravity) {
        return None;
    }
    let q_c = -a0 / norm;
    // The command's rate from the dynamics under the thrust acting now: the payload's acceleration
    // (the rigid-cable, point-mass model) and the cable's.
    let f_now = thrust + target.vehicle_force - target.payload_force * (big_m / m);
    let x_l_dd = -e3 * p.gravity + q * ((q.dot(&f_now) - big_m * l * qd2) / mm) + target.payload_force / m;
    let a0_dot = (-e_v * kx - (x_l_dd - target.acceleration) * kv) * mm;
    let qc_d = -(a0_dot - q_c * q_c.dot(&a0_dot)) / norm;
    // 2. Cable direction on the sphere.
    let e_q = q.cross(&q.cross(&q_c));
    let e_qd = qd - q_c.cross(&qc_d).cross(&q);
    let (kq, kw) = (g.cable * g.cable, 2.0 * g.damping * g.cable);
    let f_n = q * a.dot(&q);
    let f_pd = (e_q * kq + e_qd * kw) * (big_m * l);
    let f_ff = q.cross(&qd) * (big_m * l * q.dot(&q_c.cross(&qc_d)));
    let f_virtual = f_n + f_pd - f_ff;
    let f = f_virtual - target.vehicle_force + target.payload_force * (big_m / m);
    // 3. Attitude on SO(3): body z along f, body x towards the reference yaw.
    let (psi, theta, phi) = (x[6], x[8], x[10]);
    if theta.cos().abs() < 1e-6 {
        return None;
    }
    let rot = rotation(psi, theta, phi);
    let u1 = f.dot(&rot.column(2).into_owned());
    let f_norm = f.norm();
    if !(f_norm > 0.0) {
        return None;
    }
    let b3 = f / f_norm;
    let b1d = Vector3::new(target.yaw.cos(), target.yaw.sin(), 0.0);
    let b2 = b3.cross(&b1d);
    let b2_norm = b2.norm();
    if !(b2_norm > 1e-9) {
        return None;
    }
    let b2 = b2 / b2_norm;
    let rot_c = Matrix3::from_columns(&[b2.cross(&b3), b2, b3]);
    let e_r = vee(&(rot_c.transpose() * rot - rot.transpose() * rot_c)) * 0.5;
    let w = euler_rate_map(theta, phi);
    let omega = w * Vector3::new(x[7], x[9], x[11]);
    let inertia = Matrix3::from_diagonal(&Vector3::new(p.ix, p.iy, p.iz));
    let (kr, ko) = (g.attitude * g.attitude, 2.0 * g.damping * g.attitude);
    let tau_body = -(inertia * (e_r * kr + omega * ko)) + omega.cross(&(inertia * omega));
    // Generalized torques: τ_body = W^-T τ, so τ = Wᵀ τ_body, in the order [τψ τθ τφ].
    let tau = w.transpose() * tau_body;
    let u = Input::new(u1, tau[0], tau[1], tau[2]);
    u.iter().all(|v| v.is_finite()).then_some((u, rot.column(2) * u1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{derivative, Output};
    use crate::mpc::{Controller, ControllerKind, EstimatorKind, Measurement, ReferenceInput, SettingsBuilder, SolvePath};

    fn target_at(position: [f64; 3]) -> Target {
        Target {
            position: Vector3::from(position),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
            vehicle_force: Vector3::zeros(),
            payload_force: Vector3::zeros(),
        }
    }

    fn full_state_law() -> Controller {
        let s = SettingsBuilder::default()
            .kind(ControllerKind::Nonlinear)
            .estimator(EstimatorKind::FullState)
            .build()
            .unwrap();
        Controller::new(s).unwrap()
    }

    #[test]
    fn at_its_target_the_law_asks_for_the_hover_input() {
        let p = Params::default();
        let mut x = State::zeros();
        (x[0], x[2], x[4]) = (1.0, 2.0, 3.0);
        let hover = p.hover_input();
        let (u, f) = input(&p, &DEFAULT_GAINS, &x, &target_at([1.0, 2.0, 3.0]), &(Vector3::z() * hover[0])).unwrap();
        assert!((u - hover).amax() < 1e-12, "u = {u}");
        assert!((f - Vector3::z() * hover[0]).amax() < 1e-12);
        // And it is an equilibrium of the plant.
        assert!(derivative(&p, &x, &u).unwrap().amax() < 1e-12);
    }

    #[test]
    fn the_law_pushes_the_right_way_and_damps_the_swing() {
        let p = Params::default();
        let hover = Vector3::z() * p.hover_thrust();
        // Behind the target in x: the body z axis has to tilt towards +x, a positive pitch
        // (R e3 = [sθ cφ, …] at ψ = 0), so the pitch torque is positive.
        let (u, _) = input(&p, &DEFAULT_GAINS, &State::zeros(), &target_at([1.0, 0.0, 0.0]), &hover).unwrap();
        assert!(u[2] > 0.0, "τθ = {} should pitch towards +x", u[2]);
        // Below the target: more thrust than hover.
        let (u, _) = input(&p, &DEFAULT_GAINS, &State::zeros(), &target_at([0.0, 0.0, 1.0]), &hover).unwrap();
        assert!(u[0] > p.hover_thrust());
        // At the target with the payload swinging towards +x (α̇ > 0): the law moves the
        // vehicle after the payload, i.e. pitches towards +x, which takes energy out of the swing.
        let mut x = State::zeros();
        x[13] = 0.5;
        let (u, _) = input(&p, &DEFAULT_GAINS, &x, &target_at([0.0, 0.0, 0.0]), &hover).unwrap();
        assert!(u[2] > 0.0, "τθ = {}", u[2]);
    }

    #[test]
    fn far_from_the_target_the_cable_is_never_asked_to_push() {
        let p = Params::default();
        let hover = Vector3::z() * p.hover_thrust();
        // 100 m above the target, and 100 m beside it: unsaturated, the first would ask for a
        // cable pushing the payload down at 10 g, the second for a horizontal cable.
        for target in [[0.0, 0.0, -100.0], [100.0, 0.0, 0.0]] {
            let (u, f) = input(&p, &DEFAULT_GAINS, &State::zeros(), &target_at(target), &hover).unwrap();
            assert!(u[0] > 0.0 && f[2] > 0.0, "{target:?}: u = {u}, f = {f}");
            // The commanded payload force is at most 0.5 g from the weight's.
            let a0 = f / p.total_mass() - Vector3::z() * p.gravity;
            assert!(a0.norm() <= 0.5 * p.gravity * (1.0 + 1e-9), "{target:?}: {}", a0.norm());
        }
    }

    #[test]
    fn the_disturbance_states_are_read_as_the_forces_that_cause_them() {
        // d = M⁻¹ Q for the generalized force Q of a force on the vehicle, then on the payload.
        let p = Params { ip: 2e-6, ..Params::default() };
        let (m, l, mm) = (p.payload_mass, p.cable_length, p.total_mass());
        let mass = nalgebra::Matrix3::new(mm, 0.0, m * l, 0.0, mm, 0.0, m * l, 0.0, m * l * l + p.ip);
        let inv = mass.try_inverse().unwrap();
        for (on_payload, f) in [(false, 0.3), (true, 0.01)] {
            // x, y = 0 (no force on y), α: the generalized force is the moment about the joint.
            let q = Vector3::new(f, 0.0, if on_payload { f * l } else { 0.0 });
            let a = inv * q;
            let mut d = [0.0; 8];
            (d[0], d[1], d[6]) = (a[0], a[1], a[2]);
            d[2] = 0.05 / mm;
            let (vehicle, payload) = forces(&p, &d);
            let (want_v, want_p) = if on_payload { (0.0, f) } else { (f, 0.0) };
            assert!((vehicle - Vector3::new(want_v, 0.0, 0.05)).amax() < 1e-12, "{vehicle}");
            assert!((payload - Vector3::new(want_p, 0.0, 0.0)).amax() < 1e-12, "{payload}");
        }
    }

    #[test]
    fn it_reaches_the_setpoint_on_the_linear_plant() {
        let mut c = full_state_law();
        let model = c.model().clone();
        let u_eq = c.previous_input();
        let r = Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let mut x = State::zeros();
        let mut peak_beta = 0.0f64;
        for _ in 0..1500 {
            let out = c.step(&Measurement { outputs: model.c * x, state: Some(x), reference: ReferenceInput::Setpoint(r), bounds: None }).unwrap();
            assert_eq!(out.diagnostics.path, SolvePath::Nonlinear);
            x = model.a * x + model.b * (out.u - u_eq);
            peak_beta = peak_beta.max(x[14].abs());
        }
        let y = model.c * x;
        assert!((y - r).amax() < 1e-3, "y = {y}");
        // The small swing the law is chosen for: under 0.12 rad on the 2 m step in y.
        assert!(peak_beta < 0.12, "max |β| = {peak_beta}");
    }

    #[test]
    fn it_brings_a_swinging_payload_to_rest_on_the_nonlinear_plant() {
        // Exponential stability of the payload-position error (the law's claim): released
        // at the target with the cable at (0.4, −0.3) rad and moving, the swing is gone and
        // the payload is back under the vehicle at the target.
        let p = Params::default();
        let mut c = full_state_law();
        let mut x = State::zeros();
        (x[12], x[13], x[14], x[15]) = (0.4, 1.0, -0.3, 0.0);
        let r = Output::zeros();
        let dt = 1e-3;
        let mut envelope = Vec::new();
        for k in 0..800 {
            let out = c.step(&Measurement { outputs: crate::model::output(&x), state: Some(x), reference: ReferenceInput::Setpoint(r), bounds: None }).unwrap();
            for _ in 0..10 {
                x = crate::model::rk4_step(&p, &x, &out.u, dt).unwrap();
            }
            if k % 100 == 99 {
                envelope.push(x[12].abs().max(x[14].abs()));
            }
        }
        assert!(envelope[1] < 0.05, "swing after 2 s: {envelope:?}");
        assert!(envelope[7] < 1e-3, "swing after 8 s: {envelope:?}");
        let pos = Vector3::new(x[0], x[2], x[4]);
        assert!(pos.norm() < 1e-3, "the vehicle ends at {pos}");
    }
}
