//! Physical parameters of the quadrotor–payload system, with the paper's defaults and validation.

use thiserror::Error;

/// Physical parameters (paper Table 1). Build with [`Params::default`] and change fields,
/// then call [`Params::validate`]; every constructor in this crate that takes `Params`
/// validates them.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Params {
    /// Quadrotor mass M (kg).
    pub quad_mass: f64,
    /// Payload mass m (kg).
    pub payload_mass: f64,
    /// Arm length d (m); kept for completeness, the model takes generalized torques directly.
    pub arm_length: f64,
    /// Cable length l (m).
    pub cable_length: f64,
    /// Gravity g (m/s²).
    pub gravity: f64,
    /// Moment of inertia about body x, Ix (kg·m²).
    pub ix: f64,
    /// Moment of inertia about body y, Iy (kg·m²).
    pub iy: f64,
    /// Moment of inertia about body z, Iz (kg·m²).
    pub iz: f64,
    /// Payload moment of inertia Ip (kg·m²).
    pub ip: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            quad_mass: 0.4,
            payload_mass: 0.03,
            arm_length: 0.1,
            cable_length: 0.35,
            gravity: 9.8,
            ix: 1.77e-3,
            iy: 1.77e-3,
            iz: 3.54e-3,
            ip: 1.0e-6,
        }
    }
}

/// Errors of the physics layer: bad parameters, or a state the model cannot evaluate.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A parameter is non-finite or non-positive.
    #[error("parameter `{name}` must be a finite positive number, got {value}")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Offending value.
        value: f64,
    },
    /// The Euler-angle kinematics are singular (pitch θ at ±90°).
    #[error("attitude singularity: pitch theta = {theta} rad is within {margin} rad of ±90°")]
    Singular {
        /// Pitch angle (rad).
        theta: f64,
        /// Distance to the singularity below which evaluation is refused (rad).
        margin: f64,
    },
    /// A state or input entry is not finite, or a finite but absurdly large one made a
    /// computed result overflow.
    #[error("{what} entry {index} is not finite ({value})")]
    NonFinite {
        /// `"state"` or `"input"` for arguments; `"derivative"`, `"rk4 step"`, `"A"`, `"B"`,
        /// `"A_d"` or `"B_d"` when a computed result overflowed.
        what: &'static str,
        /// Index in the vector.
        index: usize,
        /// Offending value.
        value: f64,
    },
    /// The sampling time for discretization (or an integration step) is not a finite positive
    /// number.
    #[error("sampling time must be a finite positive number of seconds, got {0}")]
    InvalidSamplingTime(f64),
    /// Discretization was asked of a model that is already discrete.
    #[error("model is already discrete (ts = {ts} s); discretize the continuous model instead")]
    AlreadyDiscrete {
        /// The model's existing sampling time (s).
        ts: f64,
    },
    /// `[A B]·ts` is so large that its matrix exponential cannot be computed in f64.
    #[error("cannot discretize: 1-norm of [A B]·ts is {norm:e}, expected at most {limit:e}")]
    NormTooLarge {
        /// 1-norm of the scaled augmented matrix.
        norm: f64,
        /// Largest accepted 1-norm.
        limit: f64,
    },
}

impl Params {
    /// Checks that every parameter is finite and strictly positive.
    pub fn validate(&self) -> Result<(), ModelError> {
        for (name, value) in self.named() {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError::InvalidParameter { name, value });
            }
        }
        Ok(())
    }

    /// The parameters with their field names, in declaration order.
    pub fn named(&self) -> [(&'static str, f64); 9] {
        [
            ("quad_mass", self.quad_mass),
            ("payload_mass", self.payload_mass),
            ("arm_length", self.arm_length),
            ("cable_length", self.cable_length),
            ("gravity", self.gravity),
            ("ix", self.ix),
            ("iy", self.iy),
            ("iz", self.iz),
            ("ip", self.ip),
        ]
    }

    /// Total mass M + m (kg).
    pub fn total_mass(&self) -> f64 {
        self.quad_mass + self.payload_mass
    }

    /// Thrust that holds the system at hover, (M + m) g (N).
    pub fn hover_thrust(&self) -> f64 {
        self.total_mass() * self.gravity
    }

    /// The hover input `[(M+m) g, 0, 0, 0]`.
    pub fn hover_input(&self) -> super::Input {
        super::Input::new(self.hover_thrust(), 0.0, 0.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_are_valid() {
        assert!(Params::default().validate().is_ok());
        assert!((Params::default().hover_thrust() - 4.214).abs() < 1e-12);
    }

    #[test]
    fn non_positive_and_non_finite_parameters_are_named() {
        let mut p = Params::default();
        p.cable_length = 0.0;
        assert_eq!(
            p.validate(),
            Err(ModelError::InvalidParameter { name: "cable_length", value: 0.0 })
        );
        let mut p = Params::default();
        p.ip = f64::NAN;
        let err = p.validate().unwrap_err();
        assert!(err.to_string().contains("`ip`"), "{err}");
        let mut p = Params::default();
        p.quad_mass = -1.0;
        assert!(matches!(p.validate(), Err(ModelError::InvalidParameter { name: "quad_mass", .. })));
    }
}
