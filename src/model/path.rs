//! Field paths: where in a request or a document a refused value sits, as typed segments that each layer renders its own way.
//!
//! The core names a field by what it is: `q` then the output `alpha`, `reference` then point
//! 2 then `time`. A vector entry is a [`Segment::Channel`], which knows both its name and its
//! index, so the same path renders as `q.alpha` in the domain's words ([`Display`]) and as
//! `q[6]` in a JSON document's ([`FieldPath::indexed`]), with no string to parse on the way.

use std::borrow::Cow;
use std::fmt;

use super::{INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES};

/// The named vectors whose entries a path can point at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Channels {
    /// The measured outputs `[x y z ψ θ φ α β]`.
    Outputs,
    /// The 16 states.
    States,
    /// The inputs `[u1 τψ τθ τφ]`.
    Inputs,
    /// The axes `x`, `y`, `z` of a force, a velocity or a turbulence parameter.
    Axes,
}

impl Channels {
    /// The entries' names, in order.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            Self::Outputs => &OUTPUT_NAMES,
            Self::States => &STATE_NAMES,
            Self::Inputs => &INPUT_NAMES,
            Self::Axes => &["x", "y", "z"],
        }
    }
}

/// One step of a [`FieldPath`].
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Segment {
    /// An object member, by name.
    Key(Cow<'static, str>),
    /// A list element, by position.
    Index(usize),
    /// An entry of a named vector: by name in the domain (`q.alpha`), by index in a
    /// document (`q[6]`).
    Channel(Channels, usize),
}

/// Where a refused value sits, from the root of the request or document; empty for the
/// request itself.
#[derive(Clone, Default, PartialEq, Eq, Hash)]
pub struct FieldPath(Vec<Segment>);

impl FieldPath {
    /// The root: the request or document as a whole.
    pub fn root() -> Self {
        Self(Vec::new())
    }

    /// A path of dotted member names with optional list positions, written in the code:
    /// `"penalty.linear"`, `"missions[3].duration"`. Channels are added with
    /// [`channel`](Self::channel).
    pub fn new(dotted: &'static str) -> Self {
        let mut path = Self::root();
        for part in dotted.split('.').filter(|p| !p.is_empty()) {
            let (name, mut rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
            if !name.is_empty() {
                path.0.push(Segment::Key(Cow::Borrowed(name)));
            }
            while let Some((i, after)) = rest.split_once(']') {
                match i.parse() {
                    Ok(i) => path.0.push(Segment::Index(i)),
                    Err(_) => path.0.push(Segment::Key(Cow::Owned(format!("[{i}]")))),
                }
                rest = after.strip_prefix('[').unwrap_or(after);
            }
        }
        path
    }

    /// This path followed by the member `name`.
    pub fn key(mut self, name: impl Into<Cow<'static, str>>) -> Self {
        self.0.push(Segment::Key(name.into()));
        self
    }

    /// This path followed by list position `i`.
    pub fn index(mut self, i: usize) -> Self {
        self.0.push(Segment::Index(i));
        self
    }

    /// This path followed by entry `i` of a named vector.
    pub fn channel(mut self, of: Channels, i: usize) -> Self {
        self.0.push(Segment::Channel(of, i));
        self
    }

    /// `prefix` followed by this path (a document's path inside a request field).
    pub fn under(self, prefix: &FieldPath) -> Self {
        let mut segments = prefix.0.clone();
        segments.extend(self.0);
        Self(segments)
    }

    /// Whether this is the root.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The segments, from the root.
    pub fn segments(&self) -> &[Segment] {
        &self.0
    }

    /// Whether the path starts with the member names of `dotted` (`"controller.q"`).
    pub fn starts_with(&self, dotted: &'static str) -> bool {
        let prefix = Self::new(dotted);
        self.0.starts_with(&prefix.0)
    }

    /// The path with its first `n` segments replaced by `with` (a document that names a
    /// domain field differently).
    pub fn replace_prefix(&self, n: usize, with: &FieldPath) -> Self {
        let mut segments = with.0.clone();
        segments.extend(self.0.iter().skip(n).cloned());
        Self(segments)
    }

    /// Renders the path with channels by index, as the JSON documents write them:
    /// `controller.q[6]`, `reference.waypoints[2].t`.
    pub fn indexed(&self) -> String {
        self.render(false)
    }

    fn render(&self, by_name: bool) -> String {
        let mut out = String::new();
        for s in &self.0 {
            match s {
                Segment::Key(k) => {
                    if !out.is_empty() {
                        out.push('.');
                    }
                    out.push_str(k);
                }
                Segment::Index(i) => out.push_str(&format!("[{i}]")),
                Segment::Channel(of, i) if by_name => {
                    if !out.is_empty() {
                        out.push('.');
                    }
                    out.push_str(of.names().get(*i).copied().unwrap_or("?"));
                }
                Segment::Channel(_, i) => out.push_str(&format!("[{i}]")),
            }
        }
        out
    }
}

/// The path in the domain's words, channels by name: `controller.q.alpha`, `outputs.z`,
/// `missions[1].duration`.
impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.render(true))
    }
}

impl fmt::Debug for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.render(true))
    }
}

impl From<Vec<Segment>> for FieldPath {
    fn from(segments: Vec<Segment>) -> Self {
        Self(segments)
    }
}

impl From<&'static str> for FieldPath {
    fn from(dotted: &'static str) -> Self {
        Self::new(dotted)
    }
}

impl PartialEq<&str> for FieldPath {
    fn eq(&self, other: &&str) -> bool {
        self.render(true) == *other
    }
}

impl PartialEq<str> for FieldPath {
    fn eq(&self, other: &str) -> bool {
        self.render(true) == other
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_renders_channels_by_name_in_the_domain_and_by_index_in_documents() {
        let p = FieldPath::new("controller.q").channel(Channels::Outputs, 6);
        assert_eq!(p.to_string(), "controller.q.alpha");
        assert_eq!(p.indexed(), "controller.q[6]");
        let w = FieldPath::new("reference.waypoints").index(2).key("output").channel(Channels::Outputs, 1);
        assert_eq!(w.to_string(), "reference.waypoints[2].output.y");
        assert_eq!(w.indexed(), "reference.waypoints[2].output[1]");
        assert_eq!(FieldPath::new("wind.mean").channel(Channels::Axes, 2), "wind.mean.z");
        assert_eq!(FieldPath::root().to_string(), "");
    }

    #[test]
    fn dotted_literals_parse_into_keys_and_positions() {
        let p = FieldPath::new("missions[3].controller.ny");
        assert_eq!(
            p.segments(),
            [Segment::Key("missions".into()), Segment::Index(3), Segment::Key("controller".into()), Segment::Key("ny".into())]
        );
        assert_eq!(p, "missions[3].controller.ny");
        assert_eq!(FieldPath::new("a[1][2]").segments(), [Segment::Key("a".into()), Segment::Index(1), Segment::Index(2)]);
        assert!(FieldPath::new("").is_empty());
    }

    #[test]
    fn paths_nest_and_their_prefixes_can_be_renamed() {
        let inner = FieldPath::new("controller").key("ny");
        let nested = inner.clone().under(&FieldPath::new("missions").index(1));
        assert_eq!(nested, "missions[1].controller.ny");
        assert!(nested.starts_with("missions"));
        assert!(!inner.starts_with("controller.nx"));
        let wind = FieldPath::new("wind.mean").channel(Channels::Axes, 0);
        assert_eq!(wind.replace_prefix(2, &FieldPath::new("wind.force")).indexed(), "wind.force[0]");
    }
}
