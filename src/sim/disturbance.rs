//! Disturbances: external forces on the vehicle and the payload (scheduled mean + gusts) and measurement noise.

use nalgebra::{Vector3, Vector5};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::model::{self, cable_partials, Input, ModelError, Output, Params, State, NY, OUTPUT_STATE_INDEX};

/// Wind, modelled as external forces (N, inertial frame `[x y z]`): one at the quadrotor's
/// centre, one at the payload.
///
/// The vehicle's force is `e(t)·mean + g(t)` and the payload's `e(t)·payload_mean`, where the
/// schedule `e(t)` is 0 before `onset`, rises linearly to 1 over `ramp` seconds (a step when
/// `ramp` is 0) and stays 1; each axis of the gusts `g` is an independent Ornstein–Uhlenbeck
/// process with stationary standard deviation `gust_std` and correlation time
/// `gust_time_constant` (autocorrelation `exp(−|τ|/T)`): band-limited, zero-mean, seeded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    /// Steady force on the vehicle (N), scaled by the schedule.
    pub mean: [f64; 3],
    /// Steady force on the payload (N), scaled by the schedule.
    pub payload_mean: [f64; 3],
    /// When the steady forces start (s), ≥ 0. Default 0.
    pub onset: f64,
    /// How long they take to reach full strength after `onset` (s), ≥ 0; 0 is a step. Default 0.
    pub ramp: f64,
    /// Stationary standard deviation of the gust force per axis (N), ≥ 0; 0 disables gusts.
    pub gust_std: [f64; 3],
    /// Correlation time of the gusts (s), > 0. Default 1 s.
    pub gust_time_constant: f64,
    /// Wind velocity (m/s, inertial), scaled by the schedule; it acts through `drag`.
    pub velocity: [f64; 3],
    /// Linear drag coefficients `[vehicle, payload]` (N·s/m), ≥ 0: each body feels
    /// `c (e(t)·velocity + Dryden gust − its velocity)`. 0 (the default) turns drag off.
    pub drag: [f64; 2],
    /// Dryden turbulence added to the wind velocity (acts through `drag`). Off by default.
    pub dryden: Dryden,
}

/// Dryden turbulence (the spectra of MIL-HDBK-1797 / MIL-F-8785C): gust velocities with
/// `Φu(ω) ∝ 1/(1 + (Tu ω)²)` along x and `Φ(ω) ∝ (1 + 3 (T ω)²)/(1 + (T ω)²)²` along y and z,
/// `T = length / airspeed`, each scaled to the stationary standard deviation `sigma`.
///
/// Realized exactly at any integration step: the x component is an Ornstein–Uhlenbeck
/// process, y and z are the two-state shaping filter `(1 + √3 T s)/(1 + T s)²`, stepped with
/// its exact transition and the exact noise covariance `P − Φ P Φᵀ` (P the stationary one),
/// and all start from their stationary distribution. Seeded from the mission's seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dryden {
    /// Stationary standard deviation of the gust velocity per axis `[x y z]` (m/s), ≥ 0; all 0
    /// turns the turbulence off (the default).
    pub sigma: [f64; 3],
    /// Scale lengths `[Lu Lv Lw]` (m), > 0. Default `[23, 23, 3]`: MIL-HDBK-1797's low-altitude
    /// scales at about 3 m (Lw = h, Lu = Lv = h / (0.177 + 0.000823 h)^1.2, h in ft).
    pub length: [f64; 3],
    /// Airspeed that carries the frozen turbulence past the vehicle (m/s), > 0. Default 5.
    pub airspeed: f64,
}

impl Default for Dryden {
    fn default() -> Self {
        Self { sigma: [0.0; 3], length: [23.0, 23.0, 3.0], airspeed: 5.0 }
    }
}

impl Dryden {
    /// Whether any axis is turbulent.
    pub fn is_active(&self) -> bool {
        self.sigma.iter().any(|s| *s > 0.0)
    }
}

/// The Dryden gust process of one mission (see [`Dryden`]).
#[derive(Debug, Clone)]
pub(crate) struct DrydenProcess {
    sigma: [f64; 3],
    /// x: `exp(−dt/T)` and its drive `sqrt(1 − decay²)` (unit stationary variance).
    u_decay: f64,
    u_drive: f64,
    u: f64,
    /// y, z: transition `Φ`, lower Cholesky factor of the step noise, state (unit-intensity
    /// white noise coordinates), and the time constant.
    phi: [[[f64; 2]; 2]; 2],
    chol: [[[f64; 2]; 2]; 2],
    x: [[f64; 2]; 2],
    t: [f64; 2],
}

impl DrydenProcess {
    pub(crate) fn new<R: Rng>(d: &Dryden, dt: f64, rng: &mut R) -> Self {
        let tu = d.length[0] / d.airspeed;
        let u_decay = (-dt / tu).exp();
        let mut p = Self {
            sigma: d.sigma,
            u_decay,
            u_drive: (1.0 - u_decay * u_decay).sqrt(),
            u: 0.0,
            phi: [[[0.0; 2]; 2]; 2],
            chol: [[[0.0; 2]; 2]; 2],
            x: [[0.0; 2]; 2],
            t: [d.length[1] / d.airspeed, d.length[2] / d.airspeed],
        };
        if !d.is_active() {
            return p;
        }
        p.u = rng.sample(StandardNormal);
        for k in 0..2 {
            let t = p.t[k];
            // Stationary covariance of T w1' = −w1 + η, T w2' = −w2 + w1 under unit white noise.
            let s = [[1.0 / (2.0 * t), 1.0 / (4.0 * t)], [1.0 / (4.0 * t), 1.0 / (4.0 * t)]];
            let e = (-dt / t).exp();
            let phi = [[e, 0.0], [e * dt / t, e]];
            // Q = P − Φ P Φᵀ.
            let mut fp = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    fp[i][j] = (0..2).map(|m| phi[i][m] * s[m][j]).sum();
                }
            }
            let mut q = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    q[i][j] = s[i][j] - (0..2).map(|m| fp[i][m] * phi[j][m]).sum::<f64>();
                }
            }
            p.phi[k] = phi;
            p.chol[k] = chol2(&q);
            // Start from the stationary distribution.
            let c = chol2(&s);
            let (n1, n2): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
            p.x[k] = [c[0][0] * n1, c[1][0] * n1 + c[1][1] * n2];
        }
        p
    }

    /// The gust velocity now (m/s).
    pub(crate) fn velocity(&self) -> Vector3<f64> {
        let out = |k: usize| {
            let t = self.t[k];
            let [w1, w2] = self.x[k];
            // y = K (w2 + √3 T w2'), w2' = (w1 − w2)/T, K = σ √T (unit stationary variance).
            self.sigma[k + 1] * t.sqrt() * (w2 + 3f64.sqrt() * (w1 - w2))
        };
        Vector3::new(self.sigma[0] * self.u, out(0), out(1))
    }

    /// One integration step on; no draws when the turbulence is off.
    pub(crate) fn advance<R: Rng>(&mut self, rng: &mut R) {
        if !self.sigma.iter().any(|s| *s > 0.0) {
            return;
        }
        let n: f64 = rng.sample(StandardNormal);
        self.u = self.u_decay * self.u + self.u_drive * n;
        for k in 0..2 {
            let (n1, n2): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
            let [x1, x2] = self.x[k];
            let (f, c) = (&self.phi[k], &self.chol[k]);
            self.x[k] = [
                f[0][0] * x1 + f[0][1] * x2 + c[0][0] * n1,
                f[1][0] * x1 + f[1][1] * x2 + c[1][0] * n1 + c[1][1] * n2,
            ];
        }
    }
}

/// Lower Cholesky factor of a symmetric positive semi-definite 2×2 matrix (rounding below zero
/// is taken as zero).
fn chol2(a: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let l11 = a[0][0].max(0.0).sqrt();
    let l21 = if l11 > 0.0 { a[1][0] / l11 } else { 0.0 };
    let l22 = (a[1][1] - l21 * l21).max(0.0).sqrt();
    [[l11, 0.0], [l21, l22]]
}

impl Default for Wind {
    /// No wind; gust correlation time 1 s.
    fn default() -> Self {
        Self {
            mean: [0.0; 3],
            payload_mean: [0.0; 3],
            onset: 0.0,
            ramp: 0.0,
            gust_std: [0.0; 3],
            gust_time_constant: 1.0,
            velocity: [0.0; 3],
            drag: [0.0; 2],
            dryden: Dryden::default(),
        }
    }
}

impl Wind {
    /// A constant force (N) on the vehicle, from the start, no gusts.
    pub fn constant(force: [f64; 3]) -> Self {
        Self { mean: force, ..Self::default() }
    }

    /// The schedule `e(t)` of the steady forces: 0 before `onset`, a linear ramp, then 1.
    pub fn envelope(&self, t: f64) -> f64 {
        if t < self.onset {
            0.0
        } else if self.ramp > 0.0 {
            ((t - self.onset) / self.ramp).min(1.0)
        } else {
            1.0
        }
    }

    /// Whether the gust part is active on any axis.
    pub fn has_gusts(&self) -> bool {
        self.gust_std.iter().any(|s| *s > 0.0)
    }
}

/// Gaussian measurement noise and constant sensor bias added to what the policy observes
/// (never to the plant itself).
///
/// `output_std[i]` is added to output `i` and, with the same draw, to that output's entry of
/// the measured full state, so the two views agree. `velocity_std[i]` is added to the
/// derivative entry that follows it in the state (ẋ, ẏ, ż, ψ̇, θ̇, φ̇, α̇, β̇). `output_bias[i]`
/// is added to output `i` (and its state entry) at every sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Noise {
    /// Standard deviation per output `[x y z ψ θ φ α β]` (m, rad), ≥ 0.
    pub output_std: [f64; NY],
    /// Standard deviation per velocity `[ẋ ẏ ż ψ̇ θ̇ φ̇ α̇ β̇]` (m/s, rad/s), ≥ 0.
    pub velocity_std: [f64; NY],
    /// Constant bias per output (m, rad), finite.
    pub output_bias: [f64; NY],
}

impl Noise {
    /// Noise on the outputs only.
    pub fn outputs(std: [f64; NY]) -> Self {
        Self {
            output_std: std,
            ..Self::default()
        }
    }

    /// Whether any channel is noisy.
    pub fn is_active(&self) -> bool {
        self.output_std.iter().chain(self.velocity_std.iter()).any(|s| *s > 0.0)
    }

    /// Noisy copies of the output and the full state, drawn from `rng`. Draws all 16 normals
    /// whenever any channel is noisy, so which channels are enabled does not shift the stream.
    pub(crate) fn measure<R: Rng>(&self, x: &State, rng: &mut R) -> (Output, State) {
        let mut y = model::output(x);
        let mut xm = *x;
        if self.is_active() {
            for i in 0..NY {
                let n: f64 = rng.sample(StandardNormal);
                let nv: f64 = rng.sample(StandardNormal);
                let j = OUTPUT_STATE_INDEX[i];
                y[i] += self.output_std[i] * n;
                xm[j] += self.output_std[i] * n;
                xm[j + 1] += self.velocity_std[i] * nv;
            }
        }
        for i in 0..NY {
            y[i] += self.output_bias[i];
            xm[OUTPUT_STATE_INDEX[i]] += self.output_bias[i];
        }
        (y, xm)
    }
}

/// The wind force process, advanced once per integration step (the force is held constant
/// within one RK4 step).
#[derive(Debug, Clone)]
pub(crate) struct WindProcess {
    wind: Wind,
    mean: Vector3<f64>,
    std: Vector3<f64>,
    /// `exp(−dt/T)`: exact one-step decay of the OU process.
    decay: f64,
    /// `sqrt(1 − decay²)`: keeps the stationary variance exactly `std²` at any dt.
    drive: f64,
    gust: Vector3<f64>,
}

impl WindProcess {
    /// Starts the gusts from their stationary distribution, so the statistics do not depend on
    /// how long the mission runs (a start at zero would bias short missions towards calm air).
    pub(crate) fn new<R: Rng>(wind: &Wind, dt: f64, rng: &mut R) -> Self {
        let std = Vector3::from(wind.gust_std);
        let decay = (-dt / wind.gust_time_constant).exp();
        let mut gust = Vector3::zeros();
        if wind.has_gusts() {
            for i in 0..3 {
                let n: f64 = rng.sample(StandardNormal);
                gust[i] = std[i] * n;
            }
        }
        Self {
            wind: *wind,
            mean: Vector3::from(wind.mean),
            std,
            decay,
            drive: (1.0 - decay * decay).sqrt(),
            gust,
        }
    }

    /// The forces on the vehicle and on the payload over the step starting at `t` (N).
    pub(crate) fn forces(&self, t: f64) -> Forces {
        let e = self.wind.envelope(t);
        Forces {
            vehicle: self.mean * e + self.gust,
            payload: Vector3::from(self.wind.payload_mean) * e,
        }
    }

    /// [`WindProcess::forces`] plus the drag of the relative wind (the scheduled velocity plus
    /// the turbulence `gust`) on each body at state `x` (held over the step, like the other
    /// forces).
    // Inline across codegen units: it runs at every integration step of every mission.
    #[inline]
    pub(crate) fn forces_at(&self, p: &Params, x: &State, t: f64, gust: &Vector3<f64>) -> Forces {
        let mut f = self.forces(t);
        let [c_v, c_p] = self.wind.drag;
        if c_v > 0.0 || c_p > 0.0 {
            let w = Vector3::from(self.wind.velocity) * self.wind.envelope(t) + gust;
            let v = Vector3::new(x[1], x[3], x[5]);
            let (r_a, r_b) = cable_partials(x[12], x[14]);
            let v_p = v + (r_a * x[13] + r_b * x[15]) * p.cable_length;
            f.vehicle += (w - v) * c_v;
            f.payload += (w - v_p) * c_p;
        }
        f
    }

    /// Moves the gusts one step on; no draws when gusts are off.
    pub(crate) fn advance<R: Rng>(&mut self, rng: &mut R) {
        if self.std == Vector3::zeros() {
            return;
        }
        for i in 0..3 {
            let n: f64 = rng.sample(StandardNormal);
            self.gust[i] = self.decay * self.gust[i] + self.drive * self.std[i] * n;
        }
    }
}

/// External forces (N, inertial) held over one integration step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Forces {
    /// At the quadrotor's centre.
    pub vehicle: Vector3<f64>,
    /// At the payload.
    pub payload: Vector3<f64>,
}

impl Forces {
    fn is_zero(&self) -> bool {
        self.vehicle == Vector3::zeros() && self.payload == Vector3::zeros()
    }
}

/// The plant derivative with external forces on the vehicle and on the payload.
///
/// A force `F` at the payload `ξp = ξ + l r(α, β)` has the generalized force
/// `[F; l rα·F; l rβ·F]` on `s = [x y z α β]` (the virtual work `F·δξp`); its accelerations are
/// `M(α,β)⁻¹` of that, solved with the mass matrix of docs/model.md §2 (symmetric positive definite).
pub fn derivative_with_forces(
    p: &Params,
    x: &State,
    u: &Input,
    f: &Forces,
) -> Result<State, ModelError> {
    let mut dx = derivative_with_force(p, x, u, &f.vehicle)?;
    if f.payload == Vector3::zeros() {
        return Ok(dx);
    }
    for i in 0..3 {
        if !f.payload[i].is_finite() {
            return Err(ModelError::NonFinite {
                what: "payload force",
                index: i,
                value: f.payload[i],
            });
        }
    }
    let (r_a, r_b) = cable_partials(x[12], x[14]);
    let l = p.cable_length;
    let q = Vector5::new(
        f.payload[0],
        f.payload[1],
        f.payload[2],
        l * r_a.dot(&f.payload),
        l * r_b.dot(&f.payload),
    );
    let accel = mass_matrix(p, &r_a, &r_b)
        .cholesky()
        .ok_or(ModelError::NonFinite {
            what: "payload mass matrix",
            index: 0,
            value: f64::NAN,
        })?
        .solve(&q);
    for (k, idx) in [1, 3, 5, 13, 15].into_iter().enumerate() {
        dx[idx] += accel[k];
    }
    Ok(dx)
}

/// docs/model.md §2's 5×5 mass matrix of `s = [x y z α β]`, built entry by entry from the
/// cable's partials ([`cable_partials`]) at the swing angles.
pub(crate) fn mass_matrix(p: &Params, r_a: &Vector3<f64>, r_b: &Vector3<f64>) -> nalgebra::Matrix5<f64> {
    let (m, l) = (p.payload_mass, p.cable_length);
    let cb = r_b[1];
    let mut mm = nalgebra::Matrix5::zeros();
    for i in 0..3 {
        mm[(i, i)] = p.total_mass();
        mm[(i, 3)] = m * l * r_a[i];
        mm[(3, i)] = m * l * r_a[i];
        mm[(i, 4)] = m * l * r_b[i];
        mm[(4, i)] = m * l * r_b[i];
    }
    mm[(3, 3)] = m * l * l * cb * cb + p.ip;
    mm[(4, 4)] = m * l * l + p.ip;
    mm
}

/// One RK4 step of length `dt` with the input and the external forces held over the step.
/// With zero forces this is exactly [`model::rk4_step`].
pub fn rk4_step_with_forces(
    p: &Params,
    x: &State,
    u: &Input,
    f: &Forces,
    dt: f64,
) -> Result<State, ModelError> {
    if f.is_zero() {
        return model::rk4_step(p, x, u, dt);
    }
    rk4_step_with_forces_from(p, x, u, f, dt, &derivative_with_forces(p, x, u, f)?)
}

/// [`rk4_step_with_forces`] given its first stage `k1 = derivative_with_forces(p, x, u, f)`,
/// for a caller that needs that derivative anyway: bit-identical, one evaluation fewer.
pub fn rk4_step_with_forces_from(
    p: &Params,
    x: &State,
    u: &Input,
    f: &Forces,
    dt: f64,
    k1: &State,
) -> Result<State, ModelError> {
    if f.is_zero() {
        return model::rk4_step_from(p, x, u, dt, k1);
    }
    let k1 = *k1;
    let k2 = derivative_with_forces(p, &(x + k1 * (0.5 * dt)), u, f)?;
    let k3 = derivative_with_forces(p, &(x + k2 * (0.5 * dt)), u, f)?;
    let k4 = derivative_with_forces(p, &(x + k3 * dt), u, f)?;
    Ok(x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0))
}

/// The cable tension (N) of the rigid-cable model: the force along the cable that holds the
/// payload on its sphere, `T = −r·(m ξ̈p + m g e3 − F_p)`. Positive when the cable pulls;
/// `≤ 0` means a real cable would go slack, where the rigid-rod model no longer holds.
pub fn cable_tension(p: &Params, x: &State, dx: &State, payload_force: &Vector3<f64>) -> f64 {
    let c = crate::model::CableDirection::new(x[12], x[14], x[13], x[15]);
    let xi_dd = Vector3::new(dx[1], dx[3], dx[5]);
    let rdd = c.ra * dx[13] + c.rb * dx[15] + c.curvature;
    let acc_p = xi_dd + rdd * p.cable_length;
    let m = p.payload_mass;
    -c.r.dot(&(acc_p * m + Vector3::new(0.0, 0.0, m * p.gravity) - payload_force))
}

/// The plant derivative with an extra external force `force` (N, inertial) applied at the
/// quadrotor's centre.
///
/// Exact, not an approximation: the force's generalized force on `s = [x y z α β]` is
/// `[F; 0; 0]` (it acts at ξ, which does not depend on α, β) and the rotation equations do not
/// see it. Since the translation–swing equations are `M(α,β) s̈ = rhs`, the forced accelerations
/// are those of [`model::derivative`] plus `M(α,β)⁻¹ [F; 0; 0]`, with docs/model.md §2's mass matrix
/// rebuilt here. Note the quad alone does not accelerate at `F/(M+m)`: the payload hangs from a
/// pivot, so the initial response at hover is ≈ `F/M`; the centre of mass does accelerate at
/// exactly `F/(M+m)` while the thrust stays vertical.
pub fn derivative_with_force(
    p: &Params,
    x: &State,
    u: &Input,
    force: &Vector3<f64>,
) -> Result<State, ModelError> {
    let mut dx = model::derivative(p, x, u)?;
    if *force == Vector3::zeros() {
        return Ok(dx);
    }
    for i in 0..3 {
        if !force[i].is_finite() {
            return Err(ModelError::NonFinite { what: "wind force", index: i, value: force[i] });
        }
    }
    let accel = forced_acceleration(p, x[12], x[14], force);
    for (k, idx) in [1, 3, 5, 13, 15].into_iter().enumerate() {
        dx[idx] += accel[k];
    }
    Ok(dx)
}

/// `M(α,β)⁻¹ [F; 0; 0]` for `s = [x y z α β]` (docs/model.md §2), in closed form.
///
/// With `a = M+m`, `b = m l`, `c = m l² cβ² + Ip`, `e = m l² + Ip`, the last two rows give
/// `α̈ = −b rα·ξ̈ / c`, `β̈ = −b rβ·ξ̈ / e`; substituting, and using `rα ⟂ rβ`, `|rα| = cβ`,
/// `|rβ| = 1`, the translation block inverts to
/// `ξ̈ = F/a + kα rα (rα·F) + kβ rβ (rβ·F)` with `kα = b² / (a (a c − b² cβ²))`,
/// `kβ = b² / (a (a e − b²))`. Since `a c − b² cβ² = M m l² cβ² + (M+m) Ip` and
/// `a e − b² = M m l² + (M+m) Ip`, both are positive for valid parameters: nothing is singular,
/// even at `cos β = 0`. Closed form
/// because this runs four times per step; the test checks it against a dense solve.
fn forced_acceleration(p: &Params, alpha: f64, beta: f64, force: &Vector3<f64>) -> Vector5<f64> {
    let (m, l) = (p.payload_mass, p.cable_length);
    let (r_a, r_b) = cable_partials(alpha, beta);
    let cb = r_b[1];
    let (a, b) = (p.total_mass(), m * l);
    let c = m * l * l * cb * cb + p.ip;
    let e = m * l * l + p.ip;
    let k_a = b * b / (a * (a * c - b * b * cb * cb));
    let k_b = b * b / (a * (a * e - b * b));
    let xi = force / a + r_a * (k_a * r_a.dot(force)) + r_b * (k_b * r_b.dot(force));
    Vector5::new(xi[0], xi[1], xi[2], -b * r_a.dot(&xi) / c, -b * r_b.dot(&xi) / e)
}

/// One RK4 step of length `dt` with the input and the external force on the vehicle held over
/// the step ([`rk4_step_with_forces`] without a payload force). With a zero force this is
/// exactly [`model::rk4_step`].
pub fn rk4_step_with_force(
    p: &Params,
    x: &State,
    u: &Input,
    force: &Vector3<f64>,
    dt: f64,
) -> Result<State, ModelError> {
    rk4_step_with_forces(p, x, u, &Forces { vehicle: *force, payload: Vector3::zeros() }, dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn forced_acceleration_at_hover_matches_the_pivot_model() {
        let p = Params::default();
        let f = Vector3::new(0.1, -0.2, 0.05);
        let a = forced_acceleration(&p, 0.0, 0.0, &f);
        let (m, l) = (p.payload_mass, p.cable_length);
        // At hover x couples with α only: (M+m)ẍ + m l α̈ = F, m l ẍ + (m l² + Ip) α̈ = 0.
        let j = m * l * l + p.ip;
        let m_eff = p.total_mass() - m * m * l * l / j;
        assert!((a[0] - f[0] / m_eff).abs() < 1e-12, "{}", a[0]);
        assert!((a[1] - f[1] / m_eff).abs() < 1e-12, "{}", a[1]);
        assert!((a[2] - f[2] / p.total_mass()).abs() < 1e-12, "vertical sees the full mass");
        assert!((a[3] + m * l * a[0] / j).abs() < 1e-9);
        assert!((a[4] + m * l * a[1] / j).abs() < 1e-9);
        // The centre of mass feels F/(M+m): M ẍ + m (ẍ + l α̈) = F.
        let com = (p.total_mass() * a[0] + m * l * a[3]) / p.total_mass();
        assert!((com - f[0] / p.total_mass()).abs() < 1e-12);
    }

    #[test]
    fn closed_form_equals_the_dense_mass_matrix_solve() {
        let mut p = Params::default();
        let f = Vector3::new(0.3, -0.7, 0.2);
        for (alpha, beta) in [(0.0, 0.0), (0.3, -0.4), (-1.2, 0.9), (2.5, 1.5), (0.7, std::f64::consts::FRAC_PI_2)] {
            for mass in [0.03, 0.5] {
                p.payload_mass = mass;
                let (r_a, r_b) = cable_partials(alpha, beta);
                let mm = mass_matrix(&p, &r_a, &r_b);
                let dense = mm.cholesky().expect("SPD").solve(&Vector5::new(f[0], f[1], f[2], 0.0, 0.0));
                let closed = forced_acceleration(&p, alpha, beta, &f);
                assert!((dense - closed).norm() < 1e-9 * dense.norm(), "α={alpha} β={beta}: {dense} vs {closed}");
            }
        }
    }

    #[test]
    fn the_forced_derivative_adds_only_to_translation_and_swing() {
        let p = Params::default();
        let mut x = State::zeros();
        x[12] = 0.2;
        x[13] = -0.5;
        x[8] = 0.1;
        let u = Input::new(4.0, 0.001, -0.002, 0.003);
        let f = Vector3::new(0.1, 0.2, -0.3);
        let d0 = model::derivative(&p, &x, &u).unwrap();
        let d1 = derivative_with_force(&p, &x, &u, &f).unwrap();
        let a = forced_acceleration(&p, x[12], x[14], &f);
        for i in 0..16 {
            let want = match i {
                1 => a[0],
                3 => a[1],
                5 => a[2],
                13 => a[3],
                15 => a[4],
                _ => 0.0,
            };
            assert!((d1[i] - d0[i] - want).abs() < 1e-12, "entry {i}");
        }
        let bad = Vector3::new(f64::NAN, 0.0, 0.0);
        assert!(matches!(derivative_with_force(&p, &x, &u, &bad), Err(ModelError::NonFinite { what: "wind force", .. })));
        // Zero force: bit-for-bit the model's RK4.
        assert_eq!(rk4_step_with_force(&p, &x, &u, &Vector3::zeros(), 1e-3), model::rk4_step(&p, &x, &u, 1e-3));
    }

    #[test]
    fn ou_gusts_have_the_configured_statistics() {
        let wind = Wind {
            mean: [0.5, 0.0, -0.1],
            gust_std: [0.2, 0.0, 0.05],
            gust_time_constant: 0.05,
            ..Wind::default()
        };
        let dt = 1e-3;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut w = WindProcess::new(&wind, dt, &mut rng);
        let n = 400_000;
        let lag = 50; // one correlation time
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            xs.push(w.forces(1.0).vehicle);
            w.advance(&mut rng);
        }
        for axis in [0, 2] {
            let v: Vec<f64> = xs.iter().map(|f| f[axis]).collect();
            let mean = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64;
            let std = var.sqrt();
            assert!((mean - wind.mean[axis]).abs() < 0.1 * wind.gust_std[axis], "mean {mean}");
            assert!((std / wind.gust_std[axis] - 1.0).abs() < 0.1, "std {std}");
            let cov = (0..n - lag).map(|i| (v[i] - mean) * (v[i + lag] - mean)).sum::<f64>()
                / (n - lag) as f64;
            let rho = cov / var;
            assert!((rho - (-1.0f64).exp()).abs() < 0.08, "autocorrelation at T: {rho}");
        }
        assert!(xs.iter().all(|f| f[1] == 0.0), "a zero-std axis stays at its mean");
    }

    #[test]
    fn dryden_gusts_have_the_stated_variance_and_the_dryden_correlation() {
        // σ = (1, 0.5, 0.3) m/s; T = L/V = 0.2, 0.2 and 0.05 s at 1 ms steps.
        let d = Dryden { sigma: [1.0, 0.5, 0.3], length: [1.0, 1.0, 0.25], airspeed: 5.0 };
        let dt = 1e-3;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut p = DrydenProcess::new(&d, dt, &mut rng);
        let n = 400_000;
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            xs.push(p.velocity());
            p.advance(&mut rng);
        }
        for axis in 0..3 {
            let v: Vec<f64> = xs.iter().map(|g| g[axis]).collect();
            let mean = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64;
            assert!((var.sqrt() / d.sigma[axis] - 1.0).abs() < 0.08, "axis {axis}: std {}", var.sqrt());
            // Autocorrelation one time constant T apart: e^{-1} ≈ 0.368 for the first-order
            // (longitudinal) form; (1 + 1 − 3)·e^{-1}/2 … the two-state form gives
            // ρ(τ) = (1 − τ/(2T)) e^{−τ/T}, i.e. 0.5·e^{−1} ≈ 0.184 at τ = T.
            let t = d.length[axis] / d.airspeed;
            let lag = (t / dt).round() as usize;
            let cov = (0..n - lag).map(|i| (v[i] - mean) * (v[i + lag] - mean)).sum::<f64>() / (n - lag) as f64;
            let rho = cov / var;
            let want = if axis == 0 { (-1.0f64).exp() } else { 0.5 * (-1.0f64).exp() };
            assert!((rho - want).abs() < 0.06, "axis {axis}: ρ(T) = {rho}, want {want}");
        }
        // Off: no motion and no draws.
        let mut off = DrydenProcess::new(&Dryden::default(), dt, &mut rng);
        let before = rng.clone();
        off.advance(&mut rng);
        assert_eq!(off.velocity(), Vector3::zeros());
        assert_eq!(rng, before);
    }
}
