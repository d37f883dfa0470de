//! `BoundValues`: per-channel bounds that replace configured ones where given (a bound schedule's entries).

/// Lower and upper bounds per channel that replace a controller's configured bounds where they
/// are given; `None` keeps the configured side. Used by bound schedules and per-step overrides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundValues<const N: usize> {
    /// Lower bounds (`None`: the configured one).
    pub lower: [Option<f64>; N],
    /// Upper bounds (`None`: the configured one).
    pub upper: [Option<f64>; N],
}

impl<const N: usize> Default for BoundValues<N> {
    fn default() -> Self {
        Self { lower: [None; N], upper: [None; N] }
    }
}

impl<const N: usize> BoundValues<N> {
    /// The side `upper` (else lower) of channel `c`.
    pub fn side(&self, c: usize, upper: bool) -> Option<f64> {
        if upper {
            self.upper[c]
        } else {
            self.lower[c]
        }
    }

    /// Whether no channel gives a bound.
    pub fn is_empty(&self) -> bool {
        self.lower.iter().chain(self.upper.iter()).all(Option::is_none)
    }
}
