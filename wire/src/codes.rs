//! Decisions as Rust enums, codes only on the wire. Every message keeps its `#[repr(C)]` `u32`
//! code fields (the layout other processes agree on); a reader converts a code once, where it
//! reads the message, with `TryFrom<u32>`, and an unknown code is an error naming it, never a
//! silent fallback to a default. `From<Enum> for u32` writes it back. `as_str()`/`Display` give
//! the names the journal, the JSON output and the CLI use; serde uses the same names.

/// A code field held a value no variant has (a newer or corrupt peer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} code {code}")]
pub struct UnknownCode {
    /// What the code stands for ("alarm state", "operating phase", …).
    pub what: &'static str,
    pub code: u32,
}

/// A name that is not one of an enum's names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{name}` (expected one of:{expected})")]
pub struct UnknownName {
    pub what: &'static str,
    pub name: String,
    /// The names there are, each after a space.
    pub expected: &'static str,
}

/// Defines a wire enum: the variants with their code constant and name, and the conversions
/// (`TryFrom<u32>`, `From<Enum> for u32`, `as_str`, `Display`, `FromStr`, serde by name, and
/// comparison with a name, so that `state == "normal"` reads as it did with strings).
/// Variants are declared in order of rank: the derived `Ord` follows it.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $variant:ident = $code:path => $text:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
        )]
        pub enum $name {
            $( $(#[$vmeta])* #[serde(rename = $text)] $variant, )+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The name used in the journal, the JSON output and the CLI.
            pub const fn as_str(self) -> &'static str {
                match self {
                    $( $name::$variant => $text, )+
                }
            }

            /// The wire code.
            pub const fn code(self) -> u32 {
                match self {
                    $( $name::$variant => $code, )+
                }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = $crate::codes::UnknownCode;

            fn try_from(code: u32) -> Result<$name, $crate::codes::UnknownCode> {
                match code {
                    $( $code => Ok($name::$variant), )+
                    _ => Err($crate::codes::UnknownCode { what: $what, code }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(value: $name) -> u32 {
                value.code()
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                // `pad`, so that width and alignment (`{:<34}`) apply as they did to strings.
                f.pad(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = $crate::codes::UnknownName;

            fn from_str(s: &str) -> Result<$name, $crate::codes::UnknownName> {
                match s {
                    $( $text => Ok($name::$variant), )+
                    _ => Err($crate::codes::UnknownName {
                        what: $what,
                        name: s.to_string(),
                        expected: concat!($(" ", $text),+),
                    }),
                }
            }
        }

        impl PartialEq<str> for $name {
            fn eq(&self, other: &str) -> bool {
                self.as_str() == other
            }
        }

        impl PartialEq<&str> for $name {
            fn eq(&self, other: &&str) -> bool {
                self.as_str() == *other
            }
        }
    };
}

pub(crate) use wire_enum;
