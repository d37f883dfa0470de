//! A flexible cable for the plant: the cable choice, and a chain of rigid links with ball joints, its exact dynamics and its chord.
//!
//! The cable of docs/model.md §2 is one massless rigid rod. Here it is `N` rigid links of length
//! `l/N` joined by frictionless ball joints, the cable's mass lumped at the joints (`mass/N`
//! each, the payload at the last one), the first link hanging from the vehicle's centre of mass
//! (docs/model.md §9). Each link has the direction `r(αᵢ, βᵢ)` of §2, so the coordinates of the
//! translation–cable block are `q = [x y z α₁ β₁ … α_N β_N]`. The vehicle's rotation is decoupled
//! from them, as for the rigid cable, and is integrated by the rigid plant's own equations.
//!
//! For point masses the Euler–Lagrange equations are d'Alembert's: with the joint positions
//! `p_j(q)` and their Jacobians `J_j`, `Σ_j μ_j J_jᵀ (J_j q̈ + J̇_j q̇) = Σ_j J_jᵀ F_j`, plus the
//! payload's inertia `Ip` on the last link's angles. With `N = 1` and no cable mass this is the
//! rigid plant's mass matrix and right-hand side term for term (tested to 1e-12).
//!
//! What the controller and the metrics see is the **chord**: the direction from the vehicle to
//! the payload, as the angles α, β of §2, with their rates.
//!
//! [`CablePlant`] puts this chain and the elastic one (`super::elastic`) behind one interface for
//! the mission loop; the helpers both use (the vehicle's rotation, the chord, RK4) live here.

use nalgebra::{DMatrix, DVector, Vector3};

use crate::model::{derivative, thrust_axis, CableDirection, Input, ModelError, Params, State};

use super::Forces;

/// The plant's cable.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Cable {
    /// One massless rigid rod (docs/model.md §2), the default.
    #[default]
    Rigid,
    /// `links` rigid links with ball joints, `mass` (kg) lumped at the joints.
    Links {
        /// Number of links, 1 ..= [`MAX_LINKS`].
        links: usize,
        /// Mass of the cable (kg), ≥ 0; > 0 with more than one link (a massless joint has no
        /// dynamics).
        mass: f64,
    },
    /// `links` elastic links, each a spring–damper that pulls but cannot push, in series, with
    /// `mass` (kg) lumped at the joints ([`Elastic`](super::Elastic)).
    Elastic {
        /// Number of links, 1 ..= [`MAX_LINKS`].
        links: usize,
        /// Mass of the cable (kg), as for [`Cable::Links`].
        mass: f64,
        /// The whole cable's axial stiffness (N/m), > 0: it stretches by `F/stiffness` under a
        /// pull `F`, each link `links` times stiffer.
        stiffness: f64,
        /// The whole cable's axial damping (N·s/m), ≥ 0, each link `links` times more.
        damping: f64,
    },
}

/// The plant a [`Cable`] other than the rigid rod makes, behind one interface for the mission
/// loop.
#[derive(Debug, Clone, PartialEq)]
pub enum CablePlant {
    /// Rigid links with ball joints.
    Links(Chain),
    /// Elastic links.
    Elastic(super::Elastic),
}

impl CablePlant {
    /// The plant for `cable` on `p`, or `None` for the rigid rod (the model's own plant).
    pub fn new(p: &Params, cable: &Cable) -> Option<Self> {
        match *cable {
            Cable::Rigid => None,
            Cable::Links { links, mass } => Some(Self::Links(Chain::new(p, links, mass))),
            Cable::Elastic { links, mass, stiffness, damping } => {
                Some(Self::Elastic(super::Elastic::new(p, links, mass, stiffness, damping)))
            }
        }
    }

    /// The cable hanging straight along the rigid state's cable (see each plant's
    /// `from_rigid`).
    pub fn from_rigid(&self, x: &State) -> ChainState {
        match self {
            Self::Links(c) => c.from_rigid(x),
            Self::Elastic(e) => e.from_rigid(x),
        }
    }

    /// The vehicle and the chord as the rigid plant's 16 states.
    pub fn observe(&self, s: &ChainState) -> State {
        match self {
            Self::Links(c) => c.observe(s),
            Self::Elastic(e) => e.observe(s),
        }
    }

    /// One step of length `dt` (the input and forces held), and the least cable tension seen
    /// in it (N; ≤ 0 where the cable is slack).
    ///
    /// # Errors
    ///
    /// The rigid plant's errors for the attitude (the Euler singularity, non-finite values).
    pub fn step(&self, s: &ChainState, u: &Input, forces: &Forces, dt: f64) -> Result<(ChainState, f64), ModelError> {
        match self {
            Self::Links(c) => c.rk4_step(s, u, forces, dt),
            Self::Elastic(e) => e.step(s, u, forces, dt),
        }
    }

    /// Kinetic, potential and (for elastic links) spring energy (J).
    pub fn energy(&self, s: &ChainState) -> f64 {
        match self {
            Self::Links(c) => c.energy(s),
            Self::Elastic(e) => e.energy(s),
        }
    }

    /// Linear momentum of the vehicle, the cable and the payload (kg·m/s).
    pub fn momentum(&self, s: &ChainState) -> Vector3<f64> {
        match self {
            Self::Links(c) => c.momentum(s),
            Self::Elastic(e) => e.momentum(s),
        }
    }
}

/// Most links a chain may have.
pub const MAX_LINKS: usize = 50;

/// A flexible cable plant's state: coordinates `q`, their rates `q̇`, and the vehicle's attitude
/// and rates `[ψ ψ̇ θ θ̇ φ φ̇]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainState {
    /// Rigid links: `[x y z α₁ β₁ … α_N β_N]` (3 + 2N). Elastic links: the vehicle's and the
    /// joints' positions, `[x y z p₁ … p_N]` (3 + 3N), the payload at `p_N`.
    pub q: DVector<f64>,
    /// Its rate.
    pub qd: DVector<f64>,
    /// `[ψ ψ̇ θ θ̇ φ φ̇]`.
    pub attitude: [f64; 6],
}

/// The chain plant: the rigid plant's parameters (the cable length is the chain's) and its links.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    p: Params,
    links: usize,
    /// Mass at each joint (the payload's added at the last).
    mu: Vec<f64>,
    /// Suffix sums `S_k = Σ_{j ≥ k} μ_j`.
    suffix: Vec<f64>,
    h: f64,
}

/// The vehicle's attitude rates `[ψ̇ ψ̈ θ̇ θ̈ φ̇ φ̈]` (the rigid plant's rotation block, which no
/// cable touches) and its thrust vector `f R e3`.
pub(super) fn vehicle(p: &Params, a: &[f64; 6], u: &Input) -> Result<([f64; 6], Vector3<f64>), ModelError> {
    let mut rigid = State::zeros();
    (rigid[6], rigid[7], rigid[8], rigid[9], rigid[10], rigid[11]) = (a[0], a[1], a[2], a[3], a[4], a[5]);
    let rot = derivative(p, &rigid, u)?;
    let thrust = thrust_axis(a[0], a[2], a[4]) * u[0];
    Ok(([rot[6], rot[7], rot[8], rot[9], rot[10], rot[11]], thrust))
}

/// The vehicle's rotational kinetic energy (J): the rigid plant's energy with the vehicle
/// otherwise at rest, minus that of the state at rest.
pub(super) fn rotation_energy(p: &Params, a: &[f64; 6]) -> f64 {
    let mut rot = State::zeros();
    (rot[6], rot[7], rot[8], rot[9], rot[10], rot[11]) = (a[0], a[1], a[2], a[3], a[4], a[5]);
    crate::model::energy(p, &rot) - crate::model::energy(p, &State::zeros())
}

/// The rigid plant's 16 states for a vehicle at `xi` moving at `xi_d` with attitude `a`, and a
/// payload at `chord` from it moving at `chord_rate` relative to it: α, β are the angles of §2
/// of the chord's direction, with their rates.
pub(super) fn chord_state(xi: &Vector3<f64>, xi_d: &Vector3<f64>, a: &[f64; 6], chord: &Vector3<f64>, chord_rate: &Vector3<f64>) -> State {
    let len = chord.norm().max(f64::MIN_POSITIVE);
    let d = chord / len;
    let dd = (chord_rate - d * d.dot(chord_rate)) / len;
    let beta = d.y.clamp(-1.0, 1.0).asin();
    let alpha = d.x.atan2(-d.z);
    let xz = d.x * d.x + d.z * d.z;
    let (alpha_d, beta_d) = if xz > 1e-24 { ((-d.z * dd.x + d.x * dd.z) / xz, dd.y / xz.sqrt()) } else { (0.0, 0.0) };
    State::from([
        xi.x, xi_d.x, xi.y, xi_d.y, xi.z, xi_d.z, a[0], a[1], a[2], a[3], a[4], a[5], alpha, alpha_d, beta, beta_d,
    ])
}

/// One classic RK4 step of length `dt` of `f`, which gives a state's rate and a tension; the
/// tension returned is `f`'s at the start of the step.
pub(super) fn rk4(
    s: &ChainState,
    dt: f64,
    f: impl Fn(&ChainState) -> Result<(ChainState, f64), ModelError>,
) -> Result<(ChainState, f64), ModelError> {
    let add = |a: &ChainState, k: &ChainState, w: f64| ChainState {
        q: &a.q + &k.q * w,
        qd: &a.qd + &k.qd * w,
        attitude: std::array::from_fn(|i| a.attitude[i] + k.attitude[i] * w),
    };
    let (k1, tension) = f(s)?;
    let (k2, _) = f(&add(s, &k1, dt / 2.0))?;
    let (k3, _) = f(&add(s, &k2, dt / 2.0))?;
    let (k4, _) = f(&add(s, &k3, dt))?;
    let next = ChainState {
        q: &s.q + (&k1.q + &k2.q * 2.0 + &k3.q * 2.0 + &k4.q) * (dt / 6.0),
        qd: &s.qd + (&k1.qd + &k2.qd * 2.0 + &k3.qd * 2.0 + &k4.qd) * (dt / 6.0),
        attitude: std::array::from_fn(|i| {
            s.attitude[i] + (k1.attitude[i] + 2.0 * k2.attitude[i] + 2.0 * k3.attitude[i] + k4.attitude[i]) * (dt / 6.0)
        }),
    };
    Ok((next, tension))
}

impl Chain {
    /// The chain of `links` links and cable `mass` on the plant `p` (its `cable_length` is the
    /// chain's length).
    pub fn new(p: &Params, links: usize, mass: f64) -> Self {
        let mut mu = vec![mass / links as f64; links];
        mu[links - 1] += p.payload_mass;
        let mut suffix = vec![0.0; links + 1];
        for j in (0..links).rev() {
            suffix[j] = suffix[j + 1] + mu[j];
        }
        Self { p: *p, links, mu, suffix, h: p.cable_length / links as f64 }
    }

    /// Number of generalized coordinates of the translation–cable block.
    fn n(&self) -> usize {
        3 + 2 * self.links
    }

    fn links_of(&self, s: &ChainState) -> Vec<CableDirection> {
        (0..self.links)
            .map(|i| CableDirection::new(s.q[3 + 2 * i], s.q[4 + 2 * i], s.qd[3 + 2 * i], s.qd[4 + 2 * i]))
            .collect()
    }

    /// The chain hanging straight along the rigid state's cable, every link moving as the rigid
    /// rod does: the same vehicle, chord and rates.
    pub fn from_rigid(&self, x: &State) -> ChainState {
        let n = self.n();
        let mut q = DVector::zeros(n);
        let mut qd = DVector::zeros(n);
        for (i, s) in [0usize, 2, 4].into_iter().enumerate() {
            q[i] = x[s];
            qd[i] = x[s + 1];
        }
        for i in 0..self.links {
            (q[3 + 2 * i], q[4 + 2 * i]) = (x[12], x[14]);
            (qd[3 + 2 * i], qd[4 + 2 * i]) = (x[13], x[15]);
        }
        ChainState { q, qd, attitude: [x[6], x[7], x[8], x[9], x[10], x[11]] }
    }

    /// The vehicle and the chord as the rigid plant's 16 states: position, attitude and their
    /// rates, and the angles α, β of the direction from the vehicle to the payload.
    pub fn observe(&self, s: &ChainState) -> State {
        let links = self.links_of(s);
        let chord: Vector3<f64> = links.iter().map(|l| l.r).sum::<Vector3<f64>>() * self.h;
        let chord_rate: Vector3<f64> = links
            .iter()
            .enumerate()
            .map(|(i, l)| l.ra * s.qd[3 + 2 * i] + l.rb * s.qd[4 + 2 * i])
            .sum::<Vector3<f64>>()
            * self.h;
        let xi = Vector3::new(s.q[0], s.q[1], s.q[2]);
        let xi_d = Vector3::new(s.qd[0], s.qd[1], s.qd[2]);
        chord_state(&xi, &xi_d, &s.attitude, &chord, &chord_rate)
    }

    /// `(q̈, attitude rates)` under the input `u` and the external forces (on the vehicle, on
    /// the payload at the last joint), and the tension of the first link (N; ≤ 0 where a real
    /// cable would go slack at the vehicle).
    ///
    /// # Errors
    ///
    /// The rigid plant's errors for the attitude (the Euler singularity, non-finite values).
    pub fn derivative(&self, s: &ChainState, u: &Input, forces: &Forces) -> Result<(ChainState, f64), ModelError> {
        let (p, h, n) = (&self.p, self.h, self.n());
        let g = p.gravity;
        let links = self.links_of(s);
        // The rotation block is the rigid plant's, whatever the cable.
        let (rot, thrust) = vehicle(p, &s.attitude, u)?;

        let mut m = DMatrix::zeros(n, n);
        let mut rhs = DVector::zeros(n);
        let total = p.quad_mass + self.suffix[0];
        for c in 0..3 {
            m[(c, c)] = total;
        }
        // Forces: gravity on every mass, the payload force at the last joint.
        let f_xi = thrust + forces.vehicle + forces.payload - Vector3::z() * (total * g);
        // Σ_i c_i S_{max(a,i)}: the velocity-product terms each link's coordinates feel.
        let curv: Vec<Vector3<f64>> = links.iter().map(|l| l.curvature).collect();
        let mut xi_vp = Vector3::zeros();
        for (i, c) in curv.iter().enumerate() {
            xi_vp += c * self.suffix[i];
        }
        let xi_rhs = f_xi - xi_vp * h;
        for c in 0..3 {
            rhs[c] = xi_rhs[c];
        }
        for ia in 0..self.links {
            let la = &links[ia];
            let s_a = self.suffix[ia];
            let mut vp = Vector3::zeros();
            for (i, c) in curv.iter().enumerate() {
                vp += c * self.suffix[ia.max(i)];
            }
            // The forces below joint a: gravity on the masses from a on, the payload force.
            let below = forces.payload - Vector3::z() * (s_a * g) - vp * h;
            for (k, v) in [(3 + 2 * ia, la.ra), (4 + 2 * ia, la.rb)] {
                for c in 0..3 {
                    m[(c, k)] = s_a * h * v[c];
                    m[(k, c)] = s_a * h * v[c];
                }
                rhs[k] = h * v.dot(&below);
                for ib in 0..self.links {
                    let lb = &links[ib];
                    let s_ab = self.suffix[ia.max(ib)];
                    m[(k, 3 + 2 * ib)] = s_ab * h * h * v.dot(&lb.ra);
                    m[(k, 4 + 2 * ib)] = s_ab * h * h * v.dot(&lb.rb);
                }
            }
        }
        let last = 3 + 2 * (self.links - 1);
        m[(last, last)] += p.ip;
        m[(last + 1, last + 1)] += p.ip;
        let qdd = m
            .cholesky()
            .map(|c| c.solve(&rhs))
            .ok_or(ModelError::NonFinite { what: "chain mass matrix", index: 0, value: f64::NAN })?;
        if let Some(i) = qdd.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { what: "chain derivative", index: i, value: qdd[i] });
        }
        // The first link's tension from the vehicle's own equation, M ξ̈ = f + F_v − M g e3 + T r₁.
        let xi_dd = Vector3::new(qdd[0], qdd[1], qdd[2]);
        let pull = xi_dd * p.quad_mass - thrust - forces.vehicle + Vector3::z() * (p.quad_mass * g);
        let tension = pull.dot(&links[0].r);
        Ok((ChainState { q: s.qd.clone(), qd: qdd, attitude: rot }, tension))
    }

    /// One classic RK4 step of length `dt`, the input and forces held; also the first link's
    /// tension at the start of the step.
    ///
    /// # Errors
    ///
    /// As [`Chain::derivative`], at any stage.
    pub fn rk4_step(&self, s: &ChainState, u: &Input, forces: &Forces, dt: f64) -> Result<(ChainState, f64), ModelError> {
        rk4(s, dt, |s| self.derivative(s, u, forces))
    }

    /// The joints' velocities, the payload's last.
    fn joint_velocities(&self, s: &ChainState) -> Vec<Vector3<f64>> {
        let mut vel = Vector3::new(s.qd[0], s.qd[1], s.qd[2]);
        let links = self.links_of(s);
        links
            .iter()
            .enumerate()
            .map(|(j, l)| {
                vel += (l.ra * s.qd[3 + 2 * j] + l.rb * s.qd[4 + 2 * j]) * self.h;
                vel
            })
            .collect()
    }

    /// Linear momentum of the vehicle, the joints and the payload (kg·m/s).
    pub fn momentum(&self, s: &ChainState) -> Vector3<f64> {
        let xi_d = Vector3::new(s.qd[0], s.qd[1], s.qd[2]);
        self.joint_velocities(s).iter().zip(&self.mu).fold(xi_d * self.p.quad_mass, |acc, (v, m)| acc + v * *m)
    }

    /// Kinetic plus potential energy (J), the vehicle's rotation included.
    pub fn energy(&self, s: &ChainState) -> f64 {
        let p = &self.p;
        let links = self.links_of(s);
        let xi_d = Vector3::new(s.qd[0], s.qd[1], s.qd[2]);
        let mut kinetic = 0.5 * p.quad_mass * xi_d.norm_squared();
        let mut potential = p.quad_mass * p.gravity * s.q[2];
        let mut pos = Vector3::new(s.q[0], s.q[1], s.q[2]);
        for (j, (l, vel)) in links.iter().zip(self.joint_velocities(s)).enumerate() {
            pos += l.r * self.h;
            kinetic += 0.5 * self.mu[j] * vel.norm_squared();
            potential += self.mu[j] * p.gravity * pos.z;
        }
        let last = 3 + 2 * (self.links - 1);
        kinetic += 0.5 * p.ip * (s.qd[last] * s.qd[last] + s.qd[last + 1] * s.qd[last + 1]);
        kinetic + potential + rotation_energy(p, &s.attitude)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{rk4_step, Input};
    use crate::sim::{cable_tension, derivative_with_forces};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_state(rng: &mut ChaCha8Rng) -> State {
        State::from_fn(|i, _| rng.random_range(if i % 2 == 0 { -0.6..0.6 } else { -1.5..1.5 }))
    }

    fn forces(rng: &mut ChaCha8Rng) -> Forces {
        let v = |rng: &mut ChaCha8Rng| Vector3::from_fn(|_, _| rng.random_range(-0.2..0.2));
        Forces { vehicle: v(rng), payload: v(rng) }
    }

    #[test]
    fn one_massless_link_is_the_rigid_cable_term_for_term() {
        let p = Params::default();
        let chain = Chain::new(&p, 1, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let x = random_state(&mut rng);
            let u = Input::new(rng.random_range(2.0..8.0), 0.01, -0.02, 0.015);
            let f = forces(&mut rng);
            let s = chain.from_rigid(&x);
            assert!((chain.observe(&s) - x).amax() < 1e-12, "the chord of a straight chain is the rigid state");
            let (d, tension) = chain.derivative(&s, &u, &f).unwrap();
            let rigid = derivative_with_forces(&p, &x, &u, &f).unwrap();
            for (i, r) in [(0usize, 1usize), (1, 3), (2, 5), (3, 13), (4, 15)] {
                assert!((d.qd[i] - rigid[r]).abs() < 1e-10 * rigid[r].abs().max(1.0), "coordinate {i}: {} vs {}", d.qd[i], rigid[r]);
            }
            for (i, r) in [7usize, 9, 11].into_iter().enumerate() {
                assert!((d.attitude[2 * i + 1] - rigid[r]).abs() < 1e-12);
            }
            let t = cable_tension(&p, &x, &rigid, &f.payload);
            assert!((tension - t).abs() < 1e-9 * t.abs().max(1.0), "tension {tension} vs {t}");
            assert!((chain.energy(&s) - crate::model::energy(&p, &x)).abs() < 1e-12);
        }
    }

    #[test]
    fn one_link_flies_as_the_rigid_plant_over_seconds() {
        let p = Params::default();
        let chain = Chain::new(&p, 1, 0.0);
        let mut x = State::zeros();
        (x[12], x[13], x[14], x[9]) = (0.3, -0.5, -0.2, 0.1);
        let mut s = chain.from_rigid(&x);
        let u = Input::new(p.hover_thrust() * 1.02, 0.0, 1e-4, -1e-4);
        let none = Forces { vehicle: Vector3::zeros(), payload: Vector3::zeros() };
        for _ in 0..3000 {
            x = rk4_step(&p, &x, &u, 1e-3).unwrap();
            s = chain.rk4_step(&s, &u, &none, 1e-3).unwrap().0;
        }
        let gap = (chain.observe(&s) - x).amax();
        assert!(gap < 1e-6, "after 3 s the chain of one link is {gap} from the rigid plant");
    }

    #[test]
    fn ten_links_conserve_energy_in_free_flight() {
        // No input, no forces: gravity alone, so T + V is constant. The whole system falls
        // 490 m in 10 s; RK4 integrates that part exactly (a polynomial in t), and what is
        // measured is the error against the energy of the cable's own motion.
        let p = Params::default();
        let chain = Chain::new(&p, 10, 0.005);
        let mut x = State::zeros();
        (x[12], x[14]) = (0.4, -0.3);
        let mut s = chain.from_rigid(&x);
        // A bent, moving chain: each link a little further out, and turning.
        for i in 0..10 {
            s.q[3 + 2 * i] += 0.05 * i as f64;
            s.qd[3 + 2 * i] = 0.3 * (i as f64 - 4.5);
            s.qd[4 + 2 * i] = -0.2;
        }
        let e0 = chain.energy(&s);
        let mut rest = s.clone();
        rest.qd.fill(0.0);
        for i in 0..10 {
            (rest.q[3 + 2 * i], rest.q[4 + 2 * i]) = (0.0, 0.0);
        }
        let motion = e0 - chain.energy(&rest);
        assert!(motion > 1e-3, "{motion}");
        let none = Forces { vehicle: Vector3::zeros(), payload: Vector3::zeros() };
        let (m0, total) = (chain.momentum(&s), p.quad_mass + p.payload_mass + 0.005);
        let drift = |dt: f64| {
            let mut s = s.clone();
            let (mut worst, mut worst_p) = (0.0f64, 0.0f64);
            for k in 1..=(10.0 / dt).round() as usize {
                s = chain.rk4_step(&s, &Input::zeros(), &none, dt).unwrap().0;
                worst = worst.max((chain.energy(&s) - e0).abs());
                // Internal forces cancel: the momentum changes by gravity alone.
                let expected = m0 - Vector3::z() * (total * p.gravity * k as f64 * dt);
                worst_p = worst_p.max((chain.momentum(&s) - expected).amax());
            }
            (worst / motion, worst_p)
        };
        // At the default 1 ms the short links' fast modes cost 4e-5 of it (RK4's error, 16×
        // less per halving); 0.25 ms keeps it below 1e-6 (docs/model.md §9).
        let ((fine, fine_p), (default, default_p)) = (drift(2.5e-4), drift(1e-3));
        assert!(fine < 1e-6, "at 0.25 ms: {fine:.3e} of the cable's motion energy {motion}");
        assert!((1e-5..1e-4).contains(&default), "at 1 ms: {default:.3e}");
        // The momentum, in the links' angles, also to RK4's error: 2.5e-8 kg·m/s at 1 ms,
        // 9.4e-11 at 0.25 ms.
        assert!(default_p < 1e-7 && fine_p < 1e-9, "momentum off by {default_p:.3e} at 1 ms, {fine_p:.3e} at 0.25 ms");
    }
}
