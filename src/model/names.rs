//! Names of the kind enums: one list per enum gives its `name`, `Display`, `FromStr` and `NAMES`.

use std::fmt;

/// A name that is none of an enum's; says which names there are (in serde's words, so the
/// documents and the transports read alike).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownName {
    /// The name given.
    pub got: String,
    /// The names there are.
    pub expected: &'static [&'static str],
}

impl fmt::Display for UnknownName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown variant `{}`, expected ", self.got)?;
        match self.expected {
            [] => f.write_str("no variant"),
            [one] => write!(f, "`{one}`"),
            [a, b] => write!(f, "`{a}` or `{b}`"),
            all => {
                f.write_str("one of ")?;
                for (i, n) in all.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    write!(f, "`{n}`")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for UnknownName {}

/// `names!(Type { Variant => "name", … })`: `Type::NAMES`, `Type::name`, `Display` and
/// `FromStr` from one list, so a kind's names are written once for every layer.
macro_rules! names {
    ($ty:ty { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            /// Every name, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($name),+];

            /// The name used in mission files and the API.
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $name),+
                }
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = $crate::model::UnknownName;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                match s {
                    $($name => Ok(Self::$variant),)+
                    _ => Err($crate::model::UnknownName { got: s.to_string(), expected: Self::NAMES }),
                }
            }
        }
    };
}
pub(crate) use names;

#[cfg(test)]
mod tests {
    use super::UnknownName;

    #[test]
    fn an_unknown_name_lists_the_names_as_serde_does() {
        let e = |expected| UnknownName { got: "x".into(), expected }.to_string();
        assert_eq!(e(&["a"]), "unknown variant `x`, expected `a`");
        assert_eq!(e(&["a", "b"]), "unknown variant `x`, expected `a` or `b`");
        assert_eq!(e(&["a", "b", "c"]), "unknown variant `x`, expected one of `a`, `b`, `c`");
    }
}
