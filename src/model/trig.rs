//! Sine and cosine of one angle in one call, for the dynamics' inner loops.
//!
//! A 10-s mission at 1 ms evaluates [`super::derivative`] about 42,000 times, each with five
//! angles; with the C library's `sincos` the trigonometry was over half of the derivative's
//! instructions. The `libm` crate's `sincos` (the fdlibm kernels, as in musl) takes about half
//! of those instructions for the angles a flight reaches, and stays within 1 ulp of the C
//! library's (the test below checks it over many magnitudes).

/// `(sin x, cos x)`. NaN for a non-finite `x`, as [`f64::sin_cos`].
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

#[cfg(test)]
mod tests {
    use super::sin_cos;

    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    #[test]
    fn within_one_ulp_of_the_standard_library_over_many_magnitudes_and_nan_outside() {
        let mut worst = 0;
        for i in 0..200_000u32 {
            // From 1e-9 to 1e6 rad, both signs, and the multiples of π/4 nearby.
            let x = (f64::from(i) * 0.618_033_988_75).sin() * 10f64.powi((i % 16) as i32 - 9);
            let near = f64::from(i % 64) * std::f64::consts::FRAC_PI_4 + x * 1e-9;
            for v in [x, near, -near] {
                let (s, c) = sin_cos(v);
                let (s0, c0) = v.sin_cos();
                worst = worst.max(ulps(s, s0)).max(ulps(c, c0));
            }
        }
        assert!(worst <= 1, "worst difference {worst} ulp");
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sin_cos(bad);
            assert!(s.is_nan() && c.is_nan(), "{bad}");
        }
    }
}
