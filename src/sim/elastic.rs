//! An elastic cable for the plant: point masses joined by spring–dampers that pull but cannot push.
//!
//! The cable of length `l` is `N` links in series, each of rest length `l/N`, its mass lumped
//! at the joints (`mass/N` each, the payload at the last one), the first link tied to the
//! vehicle's centre of mass (docs/model.md §9). Every body is free: the coordinates are the
//! vehicle's and the joints' positions, `q = [ξ p₁ … p_N]`. A link of length `r` and rest
//! length `L` pulls both its ends towards each other with the tension
//!
//! ```text
//! T = max(0, k (r − L) + c ṙ)   when r > L,   T = 0 otherwise (slack),
//! ```
//!
//! with `k = N·stiffness` and `c = N·damping`, so that the whole cable stretches by
//! `F/stiffness` under a pull `F`. The vehicle's rotation is the rigid plant's, untouched by the
//! cable as there. The payload is a point mass here: its own inertia `Ip`, which the rigid rod
//! carries, is left out (1e-6 kg·m² against `m l²` = 3.7e-3 for the paper's plant).
//!
//! The springs are stiff, so one plant step of `dt` is split into RK4 substeps `h` short enough
//! for the chain's fastest motions, over the lightest mass `μ`: its fastest oscillation
//! `ω = 2√(k/μ)` with `h·ω ≤` [`SUBSTEP_RHO_H`] (accuracy), and its fastest decay `4c/μ` with
//! `h·4c/μ ≤` [`SUBSTEP_DECAY_H`] (stability; only a mode damped past twice critical decays
//! that fast).

use nalgebra::{DVector, Vector3};

use crate::model::{CableDirection, Input, ModelError, Params, State};

use super::chain::{chord_state, rk4, rotation_energy, vehicle, ChainState};
use super::Forces;

/// The largest `h·ω` a substep may take for the fastest oscillation: RK4's stability limit is
/// 2.8 on the imaginary axis; 0.5 keeps the fast modes' energy error small as well
/// (docs/model.md §9).
pub const SUBSTEP_RHO_H: f64 = 0.5;

/// The largest `h·4c/μ` a substep may take for the fastest decay: RK4 is stable to 2.79 on the
/// negative real axis.
pub const SUBSTEP_DECAY_H: f64 = 2.0;

/// Most substeps one plant step may need; a stiffer cable is refused before it flies.
pub const MAX_SUBSTEPS: usize = 2000;

/// The damping ratio of an elastic cable that states no damping, for the payload bouncing on
/// the whole cable: a real cable's internal friction, where none would ring for ever.
pub const DEFAULT_DAMPING_RATIO: f64 = 0.05;

/// The whole cable's damping (N·s/m) at [`DEFAULT_DAMPING_RATIO`] of critical for a payload of
/// `payload_mass` (kg) on a cable of `stiffness` (N/m): `0.05 · 2 √(stiffness · payload_mass)`.
pub fn default_damping(stiffness: f64, payload_mass: f64) -> f64 {
    DEFAULT_DAMPING_RATIO * 2.0 * (stiffness * payload_mass).sqrt()
}

/// The elastic chain plant: the rigid plant's parameters (the cable length is the chain's rest
/// length) and its links.
#[derive(Debug, Clone, PartialEq)]
pub struct Elastic {
    p: Params,
    links: usize,
    /// Mass at each joint (the payload's added at the last).
    mu: Vec<f64>,
    /// Rest length of a link.
    rest: f64,
    /// A link's stiffness (N/m) and damping (N·s/m).
    k: f64,
    c: f64,
}

impl Elastic {
    /// The chain of `links` links, cable `mass`, whole-cable `stiffness` and `damping` on the
    /// plant `p` (its `cable_length` is the chain's rest length).
    pub fn new(p: &Params, links: usize, mass: f64, stiffness: f64, damping: f64) -> Self {
        let mut mu = vec![mass / links as f64; links];
        mu[links - 1] += p.payload_mass;
        let n = links as f64;
        Self { p: *p, links, mu, rest: p.cable_length / n, k: stiffness * n, c: damping * n }
    }

    /// Bounds on the chain's fastest oscillation `2√(k/μ)` and fastest decay `4c/μ` (1/s), over
    /// the lightest mass `μ`: every mode's rate is below the larger of the two.
    pub fn fastest_rates(&self) -> (f64, f64) {
        let lightest = self.mu.iter().copied().fold(self.p.quad_mass, f64::min);
        (2.0 * (self.k / lightest).sqrt(), 4.0 * self.c / lightest)
    }

    /// The number of RK4 substeps a plant step of `dt` takes.
    pub fn substeps(&self, dt: f64) -> usize {
        let (oscillation, decay) = self.fastest_rates();
        ((dt * (oscillation / SUBSTEP_RHO_H).max(decay / SUBSTEP_DECAY_H)).ceil() as usize).max(1)
    }

    fn at(v: &DVector<f64>, j: usize) -> Vector3<f64> {
        Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2])
    }

    /// The chain hanging straight along the rigid state's cable at its static stretch (each
    /// link carrying the weight below it), every joint moving as that point of the rigid rod
    /// does.
    pub fn from_rigid(&self, x: &State) -> ChainState {
        let c = CableDirection::new(x[12], x[14], x[13], x[15]);
        let (r, rd) = (c.r, c.rate(x[13], x[15]));
        let xi = Vector3::new(x[0], x[2], x[4]);
        let xi_d = Vector3::new(x[1], x[3], x[5]);
        let n = 3 + 3 * self.links;
        let (mut q, mut qd) = (DVector::zeros(n), DVector::zeros(n));
        let mut along = 0.0;
        let mut below: f64 = self.mu.iter().sum();
        for j in 0..=self.links {
            let (p, v) = (xi + r * along, xi_d + rd * along);
            for c in 0..3 {
                (q[3 * j + c], qd[3 * j + c]) = (p[c], v[c]);
            }
            if j < self.links {
                along += self.rest + below * self.p.gravity / self.k;
                below -= self.mu[j];
            }
        }
        ChainState { q, qd, attitude: [x[6], x[7], x[8], x[9], x[10], x[11]] }
    }

    /// The vehicle and the chord (vehicle to payload) as the rigid plant's 16 states.
    pub fn observe(&self, s: &ChainState) -> State {
        let (xi, xi_d) = (Self::at(&s.q, 0), Self::at(&s.qd, 0));
        let chord = Self::at(&s.q, self.links) - xi;
        let chord_rate = Self::at(&s.qd, self.links) - xi_d;
        chord_state(&xi, &xi_d, &s.attitude, &chord, &chord_rate)
    }

    /// Link `j`'s (1-based) unit direction from joint `j − 1` to joint `j`, its length and its
    /// tension.
    fn link(&self, s: &ChainState, j: usize) -> (Vector3<f64>, f64, f64) {
        let d = Self::at(&s.q, j) - Self::at(&s.q, j - 1);
        let r = d.norm();
        if r <= self.rest {
            return (Vector3::zeros(), r, 0.0);
        }
        let dir = d / r;
        let rate = dir.dot(&(Self::at(&s.qd, j) - Self::at(&s.qd, j - 1)));
        (dir, r, (self.k * (r - self.rest) + self.c * rate).max(0.0))
    }

    /// The state's rate under the input `u` and the external forces (on the vehicle, on the
    /// payload), and the least link tension (N; 0 where a link is slack).
    ///
    /// # Errors
    ///
    /// The rigid plant's errors for the attitude (the Euler singularity, non-finite values).
    pub fn derivative(&self, s: &ChainState, u: &Input, forces: &Forces) -> Result<(ChainState, f64), ModelError> {
        let (rot, thrust) = vehicle(&self.p, &s.attitude, u)?;
        // The force on each body, the vehicle first: thrust and the external forces, then each
        // link pulling its two ends towards each other.
        let mut force = vec![Vector3::zeros(); self.links + 1];
        force[0] = thrust + forces.vehicle;
        force[self.links] += forces.payload;
        let mut least = f64::INFINITY;
        for j in 1..=self.links {
            let (dir, _, t) = self.link(s, j);
            least = least.min(t);
            force[j - 1] += dir * t;
            force[j] -= dir * t;
        }
        let mut acc = DVector::zeros(s.q.len());
        for (j, f) in force.iter().enumerate() {
            let a = f / if j == 0 { self.p.quad_mass } else { self.mu[j - 1] } - Vector3::z() * self.p.gravity;
            for c in 0..3 {
                acc[3 * j + c] = a[c];
            }
        }
        if let Some(i) = acc.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { what: "elastic cable derivative", index: i, value: acc[i] });
        }
        Ok((ChainState { q: s.qd.clone(), qd: acc, attitude: rot }, least))
    }

    /// One plant step of `dt`, in [`Elastic::substeps`] RK4 substeps with the input and forces
    /// held, and the least link tension at the substeps' starts.
    ///
    /// # Errors
    ///
    /// As [`Elastic::derivative`], at any stage.
    pub fn step(&self, s: &ChainState, u: &Input, forces: &Forces, dt: f64) -> Result<(ChainState, f64), ModelError> {
        let n = self.substeps(dt);
        let h = dt / n as f64;
        let mut s = s.clone();
        let mut least = f64::INFINITY;
        for _ in 0..n {
            let (next, t) = rk4(&s, h, |s| self.derivative(s, u, forces))?;
            (s, least) = (next, least.min(t));
        }
        Ok((s, least))
    }

    /// Kinetic, gravitational and spring energy (J), the vehicle's rotation included.
    pub fn energy(&self, s: &ChainState) -> f64 {
        let p = &self.p;
        let v0 = Self::at(&s.qd, 0);
        let mut e = 0.5 * p.quad_mass * v0.norm_squared() + p.quad_mass * p.gravity * s.q[2];
        for j in 1..=self.links {
            let v = Self::at(&s.qd, j);
            e += 0.5 * self.mu[j - 1] * v.norm_squared() + self.mu[j - 1] * p.gravity * s.q[3 * j + 2];
            let (_, r, _) = self.link(s, j);
            let stretch = (r - self.rest).max(0.0);
            e += 0.5 * self.k * stretch * stretch;
        }
        e + rotation_energy(p, &s.attitude)
    }

    /// Linear momentum of the vehicle, the joints and the payload (kg·m/s).
    pub fn momentum(&self, s: &ChainState) -> Vector3<f64> {
        (1..=self.links).fold(Self::at(&s.qd, 0) * self.p.quad_mass, |acc, j| acc + Self::at(&s.qd, j) * self.mu[j - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rk4_step;
    use crate::sim::Chain;

    fn none() -> Forces {
        Forces { vehicle: Vector3::zeros(), payload: Vector3::zeros() }
    }

    /// A swinging start: the cable out at α = 0.3, β = −0.2 and turning, the vehicle tilted.
    fn swinging() -> State {
        let mut x = State::zeros();
        (x[12], x[13], x[14], x[15], x[9]) = (0.3, -0.5, -0.2, 0.3, 0.1);
        x
    }

    #[test]
    fn hanging_at_its_static_stretch_is_an_equilibrium() {
        // Each link carries the weight below it: k (r − L) = S g, so with the whole weight's
        // thrust nothing accelerates, and the cable is longer by the weights over the stiffness.
        let p = Params::default();
        let (mass, stiffness) = (0.004, 50.0);
        let e = Elastic::new(&p, 4, mass, stiffness, 0.3);
        let s = e.from_rigid(&State::zeros());
        let u = Input::new((p.quad_mass + p.payload_mass + mass) * p.gravity, 0.0, 0.0, 0.0);
        let (d, least) = e.derivative(&s, &u, &none()).unwrap();
        assert!(d.qd.amax() < 1e-9, "accelerations {}", d.qd.amax());
        // The last link holds the payload and the last joint's cable mass.
        assert!((least - (p.payload_mass + mass / 4.0) * p.gravity).abs() < 1e-12, "{least}");
        let length = -s.q[s.q.len() - 1];
        let stretch = (0..4).map(|j| (p.payload_mass + mass * (4 - j) as f64 / 4.0) * p.gravity / (4.0 * stiffness)).sum::<f64>();
        assert!((length - p.cable_length - stretch).abs() < 1e-15, "{length} vs {}", p.cable_length + stretch);
        assert!(e.observe(&s).amax() < 1e-15, "hanging straight down, at rest");
    }

    #[test]
    fn a_stiff_link_converges_to_the_rigid_plant() {
        // One link, no cable mass, the payload a point (Ip = 0 in both): the stiffer the
        // spring, the closer the flight to the rigid rod's, the gap falling with 1/k.
        let p = Params { ip: 1e-12, ..Params::default() };
        let u = Input::new(p.hover_thrust() * 1.02, 0.0, 1e-4, -1e-4);
        let mut rigid = swinging();
        for _ in 0..2000 {
            rigid = rk4_step(&p, &rigid, &u, 1e-3).unwrap();
        }
        let gap = |stiffness: f64| {
            let e = Elastic::new(&p, 1, 0.0, stiffness, 0.0);
            let mut s = e.from_rigid(&swinging());
            for _ in 0..2000 {
                s = e.step(&s, &u, &none(), 1e-3).unwrap().0;
            }
            let o = e.observe(&s);
            [0usize, 2, 4, 12, 14].iter().map(|&i| (o[i] - rigid[i]).abs()).fold(0.0, f64::max)
        };
        // Measured: 1.67e-3 at 1e3 N/m, 1.67e-5 at 1e5 N/m.
        let (soft, stiff) = (gap(1e3), gap(1e5));
        assert!(stiff < 1e-4, "k = 1e5 N/m: {stiff:.3e} from the rigid plant after 2 s");
        assert!(stiff < soft / 30.0, "k 1e3 → 1e5: {soft:.3e} → {stiff:.3e}");
    }

    #[test]
    fn stiff_elastic_links_converge_to_rigid_links() {
        let p = Params { ip: 1e-12, ..Params::default() };
        let u = Input::new((p.quad_mass + p.payload_mass + 0.003) * p.gravity * 1.02, 0.0, 1e-4, -1e-4);
        let chain = Chain::new(&p, 5, 0.003);
        let mut c = chain.from_rigid(&swinging());
        for _ in 0..1000 {
            c = chain.rk4_step(&c, &u, &none(), 1e-3).unwrap().0;
        }
        let inextensible = chain.observe(&c);
        let e = Elastic::new(&p, 5, 0.003, 2e4, 0.0);
        let mut s = e.from_rigid(&swinging());
        for _ in 0..1000 {
            s = e.step(&s, &u, &none(), 1e-3).unwrap().0;
        }
        let gap = (e.observe(&s) - inextensible).rows(0, 6).amax().max((e.observe(&s) - inextensible).rows(12, 4).amax() / 10.0);
        // Measured: 2.0e-5.
        assert!(gap < 1e-4, "5 links at 2e4 N/m after 1 s: {gap:.3e} from the inextensible chain");
    }

    #[test]
    fn free_flight_conserves_energy_and_momentum_without_damping() {
        // No input, no forces: the momentum changes by gravity alone, −M g t e3, and with no
        // damping T + V (with the springs') is constant to RK4's error. The cable spins
        // (α̇ = 8 rad/s), so it stays taut while its axial and bending modes ring.
        let p = Params::default();
        let e = Elastic::new(&p, 10, 0.005, 100.0, 0.0);
        let mut x = swinging();
        x[13] = 8.0;
        let mut s = e.from_rigid(&x);
        // Bend it, and set the joints moving apart.
        for j in 1..=10 {
            s.q[3 * j] += 0.001 * j as f64;
            s.qd[3 * j + 1] = 0.05 * (j as f64 - 5.0);
        }
        let total = p.quad_mass + p.payload_mass + 0.005;
        let (e0, m0) = (e.energy(&s), e.momentum(&s));
        let mut rest = s.clone();
        rest.qd.fill(0.0);
        let motion = e0 - e.energy(&rest);
        assert!(motion > 1e-3, "{motion}");
        let mut worst = 0.0f64;
        for k in 1..=10_000 {
            let (next, least) = e.step(&s, &Input::zeros(), &none(), 1e-3).unwrap();
            assert!(least > 0.0, "taut throughout (step {k})");
            s = next;
            worst = worst.max((e.energy(&s) - e0).abs());
            let expected = m0 - Vector3::z() * (total * p.gravity * k as f64 * 1e-3);
            assert!((e.momentum(&s) - expected).amax() < 1e-9, "momentum at step {k}");
        }
        // Measured: 6.4e-7 of it over the 10 s (docs/model.md §9).
        assert!(worst / motion < 1e-6, "energy drift {:.3e} of the motion energy {motion}", worst / motion);
    }

    #[test]
    fn damping_only_takes_energy_out() {
        let p = Params::default();
        let e = Elastic::new(&p, 6, 0.006, 100.0, 0.5);
        let mut s = e.from_rigid(&swinging());
        for j in 1..=6 {
            s.qd[3 * j + 2] = 0.3 * (j as f64 - 3.0);
        }
        let mut last = e.energy(&s);
        let first = last;
        for _ in 0..2000 {
            s = e.step(&s, &Input::zeros(), &none(), 1e-3).unwrap().0;
            let now = e.energy(&s);
            assert!(now <= last + 1e-10, "energy rose from {last} to {now}");
            last = now;
        }
        assert!(first - last > 1e-3, "the damper took {} J", first - last);
    }

    #[test]
    fn the_substeps_follow_the_fastest_rate() {
        let p = Params::default();
        let soft = Elastic::new(&p, 1, 0.0, 10.0, 0.0);
        assert_eq!(soft.substeps(1e-3), 1, "a soft cable needs no substeps");
        let stiff = Elastic::new(&p, 10, 0.003, 1e4, 0.0);
        // μ = 0.3 g, k = 1e5 N/m per link: ω = 2 √(k/μ) = 3.65e4 /s, 74 substeps of 1 ms.
        let (oscillation, decay) = stiff.fastest_rates();
        assert!((oscillation - 2.0 * (1e5f64 / 3e-4).sqrt()).abs() < 1e-9 && decay == 0.0);
        assert_eq!(stiff.substeps(1e-3), 74);
        // Heavy damping, c = 20 N·s/m per link: it decays at 4c/μ = 2.7e5 /s, 134 substeps.
        let damped = Elastic::new(&p, 10, 0.003, 1e4, 2.0);
        assert_eq!(damped.substeps(1e-3), (1e-3 * 4.0 * 20.0 / 3e-4 / SUBSTEP_DECAY_H).ceil() as usize);
        assert_eq!(damped.substeps(1e-3), 134);
    }
}
