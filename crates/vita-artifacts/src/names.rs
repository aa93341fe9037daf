//! One way to name the variants of a fieldless enum (methods, modes, samplers, precisions),
//! and the method names every crate agrees on.

/// The names of the methods, as `config.json`, the command line and the tables write them:
/// the one list that `MethodKind` (vita-core), `LearnedMethod` (vita-baselines) and the
/// checkpoint loader (vita-ttt) read.
pub mod method_names {
    /// The meta-learned test-time-training value head.
    pub const VITA: &str = "vita";
    /// The per-frame MLP baseline.
    pub const CLIP_FT: &str = "clip-ft";
    /// The GRU baseline.
    pub const CLIP_GRU: &str = "clip-gru";
    /// Cosine of frame and task.
    pub const VLM_CL: &str = "vlm-cl";
    /// VLM-RM.
    pub const VLM_RM: &str = "vlm-rm";
    /// `t / T`.
    pub const CLOCK: &str = "clock";
}

/// Gives a fieldless enum its names from one list: `ALL` (the variants in the list's
/// order), `name()`, `parse()`, `Display` and `FromStr`, whose error is
/// "unknown WHAT 'TEXT' (a, b, c)".
///
/// ```
/// #[derive(Debug, Clone, Copy, PartialEq)]
/// pub enum Colour { Red, Green }
/// vita_artifacts::names!(Colour, "colour", { Red => "red", Green => "green" });
///
/// assert_eq!(Colour::Green.to_string(), "green");
/// assert_eq!("red".parse::<Colour>(), Ok(Colour::Red));
/// assert_eq!("blue".parse::<Colour>().unwrap_err(), "unknown colour 'blue' (red, green)");
/// assert_eq!(Colour::ALL, [Colour::Red, Colour::Green]);
/// ```
#[macro_export]
macro_rules! names {
    ($ty:ident, $what:literal, { $($variant:ident => $name:expr),+ $(,)? }) => {
        impl $ty {
            /// Every variant, in order.
            pub const ALL: [$ty; $crate::names!(@count $($variant)+)] = [$($ty::$variant),+];

            /// Its name (in configs, on the command line and in tables).
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }

            /// The variant named `text`.
            pub fn parse(text: &str) -> Option<$ty> {
                $ty::ALL.into_iter().find(|v| v.name() == text)
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = String;

            fn from_str(s: &str) -> std::result::Result<Self, String> {
                $ty::parse(s).ok_or_else(|| {
                    format!(
                        "unknown {} '{s}' ({})",
                        $what,
                        $ty::ALL.map(|v| v.name()).join(", ")
                    )
                })
            }
        }
    };
    (@count) => { 0usize };
    (@count $head:ident $($tail:ident)*) => { 1usize + $crate::names!(@count $($tail)*) };
}
