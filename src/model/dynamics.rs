//! Nonlinear Euler–Lagrange dynamics (docs/model.md §2), RK4, energy, outputs and body torques.
//!
//! Everything here works on fixed-size stack values: [`derivative`] runs four times per RK4
//! step at 1 ms, so it allocates nothing and solves the 5×5 translation–swing system in closed
//! form.

use super::{sin_cos, Input, ModelError, Output, Params, State, OUTPUT_STATE_INDEX};

/// Closest approach to the Euler-angle singularity (pitch θ = ±90°) that is still evaluated, in
/// rad: a state is refused with [`ModelError::Singular`] when `|cos θ| < SINGULARITY_MARGIN`
/// (that is, within `asin(margin)` ≈ `margin` rad of ±90°).
///
/// Why this value: it bounds `1/cos θ` and `tan θ` by 1e6, so for any finite state and input
/// the Euler-rate terms stay finite. Physically the quadrotor is meaningless long before that;
/// the margin exists to turn the singularity into an error instead of an `inf`/`NaN`. Results
/// that overflow anyway (absurd but finite rates) are reported as [`ModelError::NonFinite`].
pub const SINGULARITY_MARGIN: f64 = 1e-6;

/// The checks run on every evaluation, so the common all-good case is a branch-free fold and
/// the offending index is looked for only on failure.
#[inline]
fn check_finite(what: &'static str, v: &[f64]) -> Result<(), ModelError> {
    if v.iter().fold(true, |ok, e| ok & e.is_finite()) {
        return Ok(());
    }
    let index = v.iter().position(|e| !e.is_finite()).unwrap_or(0);
    Err(ModelError::NonFinite { what, index, value: v[index] })
}

#[inline]
fn check_params(p: &Params) -> Result<(), ModelError> {
    let values = [
        p.quad_mass,
        p.payload_mass,
        p.arm_length,
        p.cable_length,
        p.gravity,
        p.ix,
        p.iy,
        p.iz,
        p.ip,
    ];
    // `0 < v <= MAX` is false for NaN and ±inf too: one range test per parameter.
    if values.iter().fold(true, |ok, &v| ok & (v > 0.0) & (v <= f64::MAX)) {
        return Ok(());
    }
    p.validate()
}

/// Returns `(sin θ, cos θ)` of the pitch, or the singularity error.
#[inline]
fn pitch_trig(theta: f64) -> Result<(f64, f64), ModelError> {
    let (s, c) = sin_cos(theta);
    // Callers have checked θ is finite, so the cosine is never NaN.
    if c.abs() < SINGULARITY_MARGIN {
        return Err(ModelError::Singular { theta, margin: SINGULARITY_MARGIN });
    }
    Ok((s, c))
}

/// Maps the generalized Euler torques `[τψ τθ τφ]` to body torques, `W(η)^-T τ`, from the pitch
/// and roll trigonometry. Callers have already excluded the singularity.
#[inline]
fn body_torques_from(st: f64, ct: f64, sf: f64, cf: f64, u: &Input) -> [f64; 3] {
    let (t_psi, t_theta, t_phi) = (u[1], u[2], u[3]);
    let tt = st / ct;
    [
        t_phi,
        sf / ct * t_psi + cf * t_theta + sf * tt * t_phi,
        cf / ct * t_psi - sf * t_theta + cf * tt * t_phi,
    ]
}

/// Time derivative of the state, `χ̇ = f(χ, u)`, of docs/model.md §2.
///
/// Translation and swing: the 5×5 mass matrix of `[x y z α β]` is
/// `[[(M+m) I₃, m l r_α, m l r_β], [·, m l² cβ² + Ip, 0], [·, 0, m l² + Ip]]`. It is solved
/// exactly by eliminating the `(M+m) I₃` block: because `r_α·r_β = 0` the Schur complement is
/// diagonal, with entries `M m l² cβ²/(M+m) + Ip` and `M m l²/(M+m) + Ip`, both positive, so
/// no factorization (and no cancellation) is needed. Rotation: `ω = W η̇`,
/// `I ω̇ = W^-T τ − ω × Iω`, `η̈ = W^-1 (ω̇ − Ẇ η̇)`.
///
/// # Errors
///
/// [`ModelError::InvalidParameter`] for bad parameters, [`ModelError::NonFinite`] for a
/// non-finite state or input entry (or a result that overflowed, `what = "derivative"`), and
/// [`ModelError::Singular`] within `SINGULARITY_MARGIN` (1e-6 rad) of θ = ±90°. An `Ok` is always
/// finite.
pub fn derivative(p: &Params, x: &State, u: &Input) -> Result<State, ModelError> {
    check_params(p)?;
    check_finite("state", x.as_slice())?;
    check_finite("input", u.as_slice())?;
    let (st, ct) = pitch_trig(x[8])?;

    let (big_m, m, l, g, ip) = (p.quad_mass, p.payload_mass, p.cable_length, p.gravity, p.ip);
    let mm = p.total_mass();
    let ml = m * l;

    let (sp, cp) = sin_cos(x[6]);
    let (sf, cf) = sin_cos(x[10]);
    let (sa, ca) = sin_cos(x[12]);
    let (sb, cb) = sin_cos(x[14]);
    let (ad, bd) = (x[13], x[15]);

    // Generalized force on ξ minus gravity and the cable's centripetal terms
    // m l (r_αα α̇² + 2 r_αβ α̇ β̇ + r_ββ β̇²), with r_αα = [-sα cβ, 0, cα cβ],
    // r_αβ = [-cα sβ, 0, -sα sβ], r_ββ = [-sα cβ, -sβ, cα cβ].
    let u1 = u[0];
    let ad2 = ad * ad;
    let bd2 = bd * bd;
    let adbd2 = 2.0 * ad * bd;
    let fx = u1 * (cp * st * cf + sp * sf) - ml * (-sa * cb * (ad2 + bd2) - ca * sb * adbd2);
    let fy = u1 * (sp * st * cf - cp * sf) - ml * (-sb * bd2);
    let fz = u1 * (ct * cf) - mm * g - ml * (ca * cb * (ad2 + bd2) - sa * sb * adbd2);

    // Swing right-hand sides (velocity-product and gravity terms moved to the right).
    let ml2 = ml * l;
    let ga = ml2 * sb * cb * adbd2 - m * g * l * sa * cb;
    let gb = -ml2 * sb * cb * ad2 - m * g * l * ca * sb;

    let ra = [ca * cb, 0.0, sa * cb];
    let rb = [-sa * sb, cb, ca * sb];
    let ra_f = ra[0] * fx + ra[2] * fz;
    let rb_f = rb[0] * fx + rb[1] * fy + rb[2] * fz;
    let reduced = big_m * ml2 / mm;
    let add = (ga - ml * ra_f / mm) / (reduced * cb * cb + ip);
    let bdd = (gb - ml * rb_f / mm) / (reduced + ip);
    let xdd = (fx - ml * (ra[0] * add + rb[0] * bdd)) / mm;
    let ydd = (fy - ml * (rb[1] * bdd)) / mm;
    let zdd = (fz - ml * (ra[2] * add + rb[2] * bdd)) / mm;

    // Rotation.
    let (psid, thd, phid) = (x[7], x[9], x[11]);
    let wp = -st * psid + phid;
    let wq = ct * sf * psid + cf * thd;
    let wr = ct * cf * psid - sf * thd;
    let tb = body_torques_from(st, ct, sf, cf, u);
    let (ix, iy, iz) = (p.ix, p.iy, p.iz);
    let wpd = (tb[0] - (iz - iy) * wq * wr) / ix;
    let wqd = (tb[1] - (ix - iz) * wr * wp) / iy;
    let wrd = (tb[2] - (iy - ix) * wp * wq) / iz;
    // Ẇ η̇, from differentiating the rows of W.
    let v0 = wpd - (-ct * thd * psid);
    let v1 = wqd - ((-st * sf * thd + ct * cf * phid) * psid - sf * phid * thd);
    let v2 = wrd - ((-st * cf * thd - ct * sf * phid) * psid - cf * phid * thd);
    // W^-1 = [[0, sφ/cθ, cφ/cθ], [0, cφ, -sφ], [1, sφ tθ, cφ tθ]].
    let psidd = (sf * v1 + cf * v2) / ct;
    let thdd = cf * v1 - sf * v2;
    let phidd = v0 + st * psidd;

    let dx = State::from([
        x[1], xdd, x[3], ydd, x[5], zdd, psid, psidd, thd, thdd, phid, phidd, ad, add, bd, bdd,
    ]);
    check_finite("derivative", dx.as_slice())?;
    Ok(dx)
}

/// One classic fourth-order Runge–Kutta step of length `dt` with the input `u` held.
///
/// # Errors
///
/// [`ModelError::InvalidSamplingTime`] for a non-finite or non-positive `dt`; any error of
/// [`derivative`] at one of the four stages; [`ModelError::NonFinite`] with
/// `what = "rk4 step"` if the result overflowed.
pub fn rk4_step(p: &Params, x: &State, u: &Input, dt: f64) -> Result<State, ModelError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(ModelError::InvalidSamplingTime(dt));
    }
    rk4_step_from(p, x, u, dt, &derivative(p, x, u)?)
}

/// [`rk4_step`] given its first stage `k1 = derivative(p, x, u)`, for a caller that needs that
/// derivative anyway (the mission loop reads the cable tension from it): bit-identical to
/// [`rk4_step`], one derivative evaluation fewer.
///
/// # Errors
///
/// As [`rk4_step`].
pub fn rk4_step_from(p: &Params, x: &State, u: &Input, dt: f64, k1: &State) -> Result<State, ModelError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(ModelError::InvalidSamplingTime(dt));
    }
    let h = 0.5 * dt;
    let k1 = *k1;
    let k2 = derivative(p, &(x + k1 * h), u)?;
    let k3 = derivative(p, &(x + k2 * h), u)?;
    let k4 = derivative(p, &(x + k3 * dt), u)?;
    let next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
    check_finite("rk4 step", next.as_slice())?;
    Ok(next)
}

/// Total mechanical energy `T + V` (J) of the Lagrangian of docs/model.md §2, with the potential
/// zero at z = 0. Conserved when `u = 0`; its rate equals the power of the generalized forces
/// otherwise. No checks: non-finite states give non-finite energy.
pub fn energy(p: &Params, x: &State) -> f64 {
    let (m, l, g) = (p.payload_mass, p.cable_length, p.gravity);
    let (st, ct) = sin_cos(x[8]);
    let (sf, cf) = sin_cos(x[10]);
    let (sa, ca) = sin_cos(x[12]);
    let (sb, cb) = sin_cos(x[14]);
    let (ad, bd) = (x[13], x[15]);
    let (xd, yd, zd) = (x[1], x[3], x[5]);

    // Payload velocity ξ̇ + l (r_α α̇ + r_β β̇).
    let pxd = xd + l * (ca * cb * ad - sa * sb * bd);
    let pyd = yd + l * (cb * bd);
    let pzd = zd + l * (sa * cb * ad + ca * sb * bd);

    let (psid, thd, phid) = (x[7], x[9], x[11]);
    let wp = -st * psid + phid;
    let wq = ct * sf * psid + cf * thd;
    let wr = ct * cf * psid - sf * thd;

    let kinetic = 0.5 * p.quad_mass * (xd * xd + yd * yd + zd * zd)
        + 0.5 * (p.ix * wp * wp + p.iy * wq * wq + p.iz * wr * wr)
        + 0.5 * m * (pxd * pxd + pyd * pyd + pzd * pzd)
        + 0.5 * p.ip * (ad * ad + bd * bd);
    let potential = p.quad_mass * g * x[4] + m * g * (x[4] - l * ca * cb);
    kinetic + potential
}

/// The measured outputs `[x y z ψ θ φ α β]` of a state.
pub fn output(x: &State) -> Output {
    Output::from_fn(|i, _| x[OUTPUT_STATE_INDEX[i]])
}

/// Body-frame torques `τ_body = W(η)^-T [τψ τθ τφ]` (N·m) in body-rate order `[p q r]`, for
/// simulators that apply torques in the body frame. At hover this is ≈ `[τφ, τθ, τψ]`, and
/// `τ_bodyᵀ ω = τᵀ η̇` for `ω = W η̇` (the same power either way).
///
/// # Errors
///
/// [`ModelError::NonFinite`] for a non-finite state or input entry, [`ModelError::Singular`]
/// within `SINGULARITY_MARGIN` (1e-6 rad) of θ = ±90°.
pub fn body_torques(x: &State, u: &Input) -> Result<[f64; 3], ModelError> {
    check_finite("state", x.as_slice())?;
    check_finite("input", u.as_slice())?;
    let (st, ct) = pitch_trig(x[8])?;
    let (sf, cf) = sin_cos(x[10]);
    Ok(body_torques_from(st, ct, sf, cf, u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn state_from(q: [f64; 8], qd: [f64; 8]) -> State {
        State::from_fn(|i, _| if i % 2 == 0 { q[i / 2] } else { qd[i / 2] })
    }

    /// A state away from hover, with every coordinate and rate non-zero.
    fn random_state(rng: &mut ChaCha8Rng) -> State {
        State::from_fn(|i, _| {
            let scale = if i % 2 == 0 { 0.8 } else { 1.5 };
            rng.random_range(-scale..scale)
        })
    }

    fn random_input(rng: &mut ChaCha8Rng) -> Input {
        Input::new(
            rng.random_range(0.0..8.0),
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
        )
    }

    fn w_matrix(theta: f64, phi: f64) -> Matrix3<f64> {
        let (st, ct) = theta.sin_cos();
        let (sf, cf) = phi.sin_cos();
        Matrix3::new(-st, 0.0, 1.0, ct * sf, cf, 0.0, ct * cf, -sf, 0.0)
    }

    fn body_rates(x: &State) -> Vector3<f64> {
        w_matrix(x[8], x[10]) * Vector3::new(x[7], x[9], x[11])
    }

    #[test]
    fn hover_state_does_not_move_at_hover_input_anywhere() {
        let p = Params::default();
        let u = p.hover_input();
        for pos in [[0.0, 0.0, 0.0], [3.0, -2.0, 10.0], [-150.0, 42.5, -7.25]] {
            let mut x = State::zeros();
            x[0] = pos[0];
            x[2] = pos[1];
            x[4] = pos[2];
            let dx = derivative(&p, &x, &u).unwrap();
            assert!(dx.amax() < 1e-12, "derivative at hover {pos:?}: {dx}");
            let x0 = x;
            for _ in 0..1000 {
                x = rk4_step(&p, &x, &u, 1e-3).unwrap();
            }
            assert!((x - x0).amax() < 1e-12, "hover drifted: {}", x - x0);
        }
    }

    #[test]
    fn free_fall_conserves_energy_and_matches_reference_end_state() {
        let p = Params::default();
        let mut x = state_from(
            [0.0, 0.0, 0.0, 0.3, -0.2, 0.1, 0.5, 0.2],
            [0.1, 0.0, 0.0, 0.0, 0.2, -0.1, 0.3, 0.0],
        );
        let u = Input::zeros();
        let e0 = energy(&p, &x);
        let mut max_drift: f64 = 0.0;
        for _ in 0..2000 {
            x = rk4_step(&p, &x, &u, 1e-3).unwrap();
            max_drift = max_drift.max((energy(&p, &x) - e0).abs());
        }
        assert!(max_drift < 1e-9, "energy drift {max_drift:e} J");
        let want =
            [0.202641, 0.000815, -19.603138, 0.260805, 0.201366, -0.094650, 1.097370, 0.166070];
        let got = output(&x);
        for (i, w) in want.iter().enumerate() {
            assert!((got[i] - w).abs() < 1e-5, "q[{i}] = {} , reference {w}", got[i]);
        }
    }

    /// dE/dt along the flow must equal the power of the generalized forces,
    /// u1 (R e3)·ξ̇ + τᵀ η̇; this checks translation, swing and rotation together.
    #[test]
    fn energy_rate_equals_power_of_generalized_forces() {
        let p = Params::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let x = random_state(&mut rng);
            let u = random_input(&mut rng);
            let f = derivative(&p, &x, &u).unwrap();
            let h = 1e-6;
            let rate = (energy(&p, &(x + f * h)) - energy(&p, &(x - f * h))) / (2.0 * h);
            let (sp, cp) = x[6].sin_cos();
            let (st, ct) = x[8].sin_cos();
            let (sf, cf) = x[10].sin_cos();
            let re3 = Vector3::new(cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf);
            let power = u[0] * re3.dot(&Vector3::new(x[1], x[3], x[5]))
                + u[1] * x[7]
                + u[2] * x[9]
                + u[3] * x[11];
            assert!(
                (rate - power).abs() < 1e-6 * (1.0 + power.abs()),
                "dE/dt {rate} vs power {power}"
            );
        }
    }

    /// The closed-form elimination must equal a generic solve of the assembled 5×5 system.
    #[test]
    fn translation_and_swing_match_a_cholesky_solve_of_the_5x5_system() {
        let p = Params { ip: 3e-4, ..Params::default() };
        let (big_m, m, l, g, ip) = (p.quad_mass, p.payload_mass, p.cable_length, p.gravity, p.ip);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let x = random_state(&mut rng);
            let u = random_input(&mut rng);
            let f = derivative(&p, &x, &u).unwrap();
            let (a, b, ad, bd) = (x[12], x[14], x[13], x[15]);
            let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
            let ra = Vector3::new(ca * cb, 0.0, sa * cb);
            let rb = Vector3::new(-sa * sb, cb, ca * sb);
            let raa = Vector3::new(-sa * cb, 0.0, ca * cb);
            let rab = Vector3::new(-ca * sb, 0.0, -sa * sb);
            let rbb = Vector3::new(-sa * cb, -sb, ca * cb);
            let mut mass = SMatrix::<f64, 5, 5>::zeros();
            for i in 0..3 {
                mass[(i, i)] = big_m + m;
                mass[(i, 3)] = m * l * ra[i];
                mass[(3, i)] = m * l * ra[i];
                mass[(i, 4)] = m * l * rb[i];
                mass[(4, i)] = m * l * rb[i];
            }
            mass[(3, 3)] = m * l * l * cb * cb + ip;
            mass[(4, 4)] = m * l * l + ip;
            let (sp, cp) = x[6].sin_cos();
            let (st, ct) = x[8].sin_cos();
            let (sf, cf) = x[10].sin_cos();
            let re3 = Vector3::new(cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf);
            let fxi = re3 * u[0]
                - Vector3::new(0.0, 0.0, (big_m + m) * g)
                - (raa * ad * ad + rab * 2.0 * ad * bd + rbb * bd * bd) * (m * l);
            let rhs = SVector::<f64, 5>::from([
                fxi[0],
                fxi[1],
                fxi[2],
                2.0 * m * l * l * sb * cb * ad * bd - m * g * l * sa * cb,
                -m * l * l * sb * cb * ad * ad - m * g * l * ca * sb,
            ]);
            let acc = mass.cholesky().expect("mass matrix must be SPD").solve(&rhs);
            let ours = [f[1], f[3], f[5], f[13], f[15]];
            for i in 0..5 {
                assert!(
                    (acc[i] - ours[i]).abs() < 1e-10 * (1.0 + acc[i].abs()),
                    "{i}: {} vs {}",
                    acc[i],
                    ours[i]
                );
            }
        }
    }

    /// Euler's equation I ω̇ + ω × Iω = τ_body, with ω̇ taken by differentiating ω = W η̇ along
    /// the flow: an independent check of η̈ = W^-1 (ω̇ − Ẇ η̇).
    #[test]
    fn rotation_satisfies_eulers_equation() {
        let p = Params::default();
        let inertia = Matrix3::from_diagonal(&Vector3::new(p.ix, p.iy, p.iz));
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let x = random_state(&mut rng);
            let u = random_input(&mut rng);
            let f = derivative(&p, &x, &u).unwrap();
            let h = 1e-6;
            let wdot = (body_rates(&(x + f * h)) - body_rates(&(x - f * h))) / (2.0 * h);
            let w = body_rates(&x);
            let lhs = inertia * wdot + w.cross(&(inertia * w));
            let tb = body_torques(&x, &u).unwrap();
            for i in 0..3 {
                assert!((lhs[i] - tb[i]).abs() < 1e-8, "axis {i}: {} vs {}", lhs[i], tb[i]);
            }
        }
    }

    #[test]
    fn singularity_is_an_error_not_a_nan() {
        let p = Params::default();
        let half_pi = std::f64::consts::FRAC_PI_2;
        let u = p.hover_input();
        for theta in [half_pi, -half_pi, half_pi - 5e-7, half_pi + 5e-7, 3.0 * half_pi] {
            let mut x = State::zeros();
            x[8] = theta;
            x[7] = 0.3;
            x[11] = -0.2;
            let err = derivative(&p, &x, &u).unwrap_err();
            assert_eq!(err, ModelError::Singular { theta, margin: SINGULARITY_MARGIN });
            assert!(matches!(body_torques(&x, &u), Err(ModelError::Singular { .. })));
            assert!(matches!(rk4_step(&p, &x, &u, 1e-3), Err(ModelError::Singular { .. })));
        }
        // Just outside the margin the answer is finite.
        let mut x = State::zeros();
        x[8] = half_pi - 1e-5;
        x[7] = 0.3;
        x[9] = 0.1;
        x[11] = -0.2;
        let dx = derivative(&p, &x, &u).unwrap();
        assert!(dx.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn non_finite_state_and_input_are_rejected_with_their_index() {
        let p = Params::default();
        let mut x = State::zeros();
        x[5] = f64::NAN;
        assert!(matches!(
            derivative(&p, &x, &p.hover_input()),
            Err(ModelError::NonFinite { what: "state", index: 5, .. })
        ));
        let mut u = p.hover_input();
        u[2] = f64::INFINITY;
        assert_eq!(
            derivative(&p, &State::zeros(), &u),
            Err(ModelError::NonFinite { what: "input", index: 2, value: f64::INFINITY })
        );
        assert!(matches!(
            body_torques(&State::zeros(), &u),
            Err(ModelError::NonFinite { what: "input", .. })
        ));
        assert!(matches!(
            rk4_step(&p, &x, &p.hover_input(), 1e-3),
            Err(ModelError::NonFinite { .. })
        ));
    }

    #[test]
    fn overflowing_result_is_an_error_not_a_nan() {
        let p = Params::default();
        let mut x = State::zeros();
        x[13] = 1e200; // α̇² overflows
        x[15] = 1e200;
        assert!(matches!(
            derivative(&p, &x, &p.hover_input()),
            Err(ModelError::NonFinite { what: "derivative", .. })
        ));
    }

    #[test]
    fn invalid_parameters_and_step_are_rejected() {
        let p = Params { cable_length: -0.35, ..Params::default() };
        assert!(matches!(
            derivative(&p, &State::zeros(), &Input::zeros()),
            Err(ModelError::InvalidParameter { name: "cable_length", .. })
        ));
        let p = Params::default();
        for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            let r = rk4_step(&p, &State::zeros(), &p.hover_input(), dt);
            assert!(matches!(r, Err(ModelError::InvalidSamplingTime(_))), "dt {dt}: {r:?}");
        }
    }

    #[test]
    fn body_torques_at_hover_are_a_permutation_and_preserve_power() {
        let u = Input::new(4.2, 0.011, -0.022, 0.033);
        let tb = body_torques(&State::zeros(), &u).unwrap();
        assert_eq!(tb, [0.033, -0.022, 0.011]);

        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let x = random_state(&mut rng);
            let u = random_input(&mut rng);
            let tb = Vector3::from(body_torques(&x, &u).unwrap());
            let w = body_rates(&x);
            let body_power = tb.dot(&w);
            let euler_power = u[1] * x[7] + u[2] * x[9] + u[3] * x[11];
            assert!((body_power - euler_power).abs() < 1e-14, "{body_power} vs {euler_power}");
            // And it really is W^-T τ.
            let back = w_matrix(x[8], x[10]).transpose() * tb;
            assert!((back - Vector3::new(u[1], u[2], u[3])).amax() < 1e-14);
        }
    }

    #[test]
    fn output_picks_the_generalized_coordinates() {
        let x = State::from_fn(|i, _| i as f64);
        assert_eq!(output(&x), Output::from([0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0]));
    }

    /// Halving the step must cut the error by about 2⁴ = 16.
    #[test]
    fn rk4_converges_at_fourth_order() {
        let p = Params::default();
        let x0 = state_from(
            [0.0, 0.0, 0.0, 0.3, -0.4, 0.5, 0.6, -0.4],
            [0.5, -0.3, 0.2, 0.8, 0.6, -0.9, 1.2, 1.5],
        );
        let u = Input::new(5.0, 0.002, -0.003, 0.004);
        let run = |n: usize| {
            let dt = 0.5 / n as f64;
            let mut x = x0;
            for _ in 0..n {
                x = rk4_step(&p, &x, &u, dt).unwrap();
            }
            x
        };
        let reference = run(8000);
        let errors: Vec<f64> = [25, 50, 100].iter().map(|&n| (run(n) - reference).amax()).collect();
        for pair in errors.windows(2) {
            let ratio = pair[0] / pair[1];
            assert!((13.0..19.0).contains(&ratio), "error ratio {ratio} (errors {errors:?})");
        }
    }
}
