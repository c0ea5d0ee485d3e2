//! The documented range of every parameter, in one table per parameter section, checked by the
//! section's `validate()` and printed in `docs/parameters.md`.
//!
//! A section is checked through its serde form (the names and values a parameter file uses),
//! so the table and the struct meet by field name and a field without a range is found by the
//! tests. NaN and infinities fall outside every range of reals; counts have upper bounds that
//! keep a frame's work and memory bounded.

use serde::Serialize;

use crate::base::error::{Error, Result};

/// The values a parameter accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    /// A finite real number between `min` and `max`, each end included unless `open`.
    Real {
        /// Lower end.
        min: f64,
        /// Whether `min` itself is refused.
        min_open: bool,
        /// Upper end.
        max: f64,
        /// Whether `max` itself is refused.
        max_open: bool,
    },
    /// An integer in `min..=max`; for an optional one, also unset (derived).
    Int {
        /// Smallest value.
        min: u64,
        /// Largest value.
        max: u64,
    },
    /// `true` or `false`.
    Bool,
}

impl Range {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64) -> Self {
        Self::Real {
            min,
            min_open: false,
            max,
            max_open: false,
        }
    }
    /// `(min, max]`.
    pub const fn above(min: f64, max: f64) -> Self {
        Self::Real {
            min,
            min_open: true,
            max,
            max_open: false,
        }
    }
    /// `[min, max)`.
    pub const fn below(min: f64, max: f64) -> Self {
        Self::Real {
            min,
            min_open: false,
            max,
            max_open: true,
        }
    }
    /// `(min, max)`.
    pub const fn open(min: f64, max: f64) -> Self {
        Self::Real {
            min,
            min_open: true,
            max,
            max_open: true,
        }
    }
    /// `min..=max`.
    pub const fn int(min: u64, max: u64) -> Self {
        Self::Int { min, max }
    }

    /// Whether a real `v` is accepted.
    pub fn accepts_real(&self, v: f64) -> bool {
        match *self {
            Self::Real {
                min,
                min_open,
                max,
                max_open,
            } => {
                v.is_finite()
                    && (if min_open { v > min } else { v >= min })
                    && (if max_open { v < max } else { v <= max })
            }
            Self::Int { .. } | Self::Bool => false,
        }
    }

    /// Whether an integer `v` is accepted.
    pub fn accepts_int(&self, v: i128) -> bool {
        match *self {
            Self::Int { min, max } => v >= min as i128 && v <= max as i128,
            // An integer where a real is asked reads as that real (TOML `1` for `1.0`).
            Self::Real { .. } => self.accepts_real(v as f64),
            Self::Bool => false,
        }
    }

    /// The range as the docs and the errors write it: `(0, 1]`, `1..=20`, `true or false`.
    pub fn describe(&self) -> String {
        match *self {
            Self::Real {
                min,
                min_open,
                max,
                max_open,
            } => format!(
                "{}{}, {}{}",
                if min_open { '(' } else { '[' },
                num(min),
                num(max),
                if max_open { ')' } else { ']' }
            ),
            Self::Int { min, max } => format!("{}..={}", min, num(max as f64)),
            Self::Bool => "true or false".into(),
        }
    }
}

/// A number as the range table writes it: `1e6` rather than `1000000`.
fn num(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-3) {
        let e = v.abs().log10().floor() as i32;
        let m = v / 10f64.powi(e);
        if (m - m.round()).abs() < 1e-9 {
            return format!("{}e{e}", m.round());
        }
        return format!("{v:e}");
    }
    format!("{v}")
}

/// One parameter's range: its dotted name (`lk.epsilon`), the values it accepts, and what the
/// ends mean where that needs a word (`< 0 disables the check`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldRange {
    /// `section.field`, as in a parameter file.
    pub name: &'static str,
    /// Accepted values.
    pub range: Range,
    /// What some values mean, or why the bound is where it is ("" when nothing needs saying).
    pub note: &'static str,
}

/// A [`FieldRange`].
pub const fn field(name: &'static str, range: Range, note: &'static str) -> FieldRange {
    FieldRange { name, range, note }
}

/// Checks every field of `section` (a serialisable parameter struct) against `ranges`; the
/// error names the field, its value and its range. Unset optional fields are not checked.
pub fn check_fields<S: Serialize>(section: &S, ranges: &[FieldRange]) -> Result<()> {
    let table = match toml::Table::try_from(section) {
        Ok(t) => t,
        Err(e) => {
            // Only an integer beyond TOML's i64 gets here (a seed set from Rust or Python).
            let name = ranges.first().map_or("parameters", |r| r.name);
            return Err(Error::param(
                name,
                format!("a value of this section cannot be written to a parameter file: {e}"),
            ));
        }
    };
    for r in ranges {
        let key = r.name.rsplit('.').next().unwrap_or(r.name);
        let Some(v) = table.get(key) else { continue };
        let ok = match v {
            toml::Value::Float(f) => r.range.accepts_real(*f),
            toml::Value::Integer(i) => r.range.accepts_int(i128::from(*i)),
            toml::Value::Boolean(_) => r.range == Range::Bool,
            _ => false,
        };
        if !ok {
            let note = if r.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", r.note)
            };
            return Err(Error::param(
                r.name,
                format!("must be in {}{note}, got {v}", r.range.describe()),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_accept_what_they_say_and_refuse_the_rest() {
        let r = Range::above(0.0, 1.0);
        assert_eq!(r.describe(), "(0, 1]");
        assert!(r.accepts_real(1.0) && r.accepts_real(1e-9));
        for v in [0.0, -1.0, 1.0 + 1e-9, f64::NAN, f64::INFINITY] {
            assert!(!r.accepts_real(v), "{v}");
        }
        let i = Range::int(1, 20);
        assert_eq!(i.describe(), "1..=20");
        assert!(i.accepts_int(20) && !i.accepts_int(0) && !i.accepts_int(21));
        assert_eq!(Range::int(0, 1_000_000).describe(), "0..=1e6");
        assert_eq!(Range::closed(-1e3, 1.5e-4).describe(), "[-1000, 1.5e-4]");
    }

    #[derive(Serialize)]
    struct S {
        a: f32,
        n: usize,
        o: Option<usize>,
    }

    #[test]
    fn a_section_is_checked_field_by_field_by_name() {
        let ranges = [
            field("s.a", Range::above(0.0, 10.0), ""),
            field("s.n", Range::int(1, 5), "bounded"),
            field("s.o", Range::int(1, 5), ""),
        ];
        check_fields(
            &S {
                a: 1.0,
                n: 2,
                o: None,
            },
            &ranges,
        )
        .unwrap();
        let e = check_fields(
            &S {
                a: f32::NAN,
                n: 2,
                o: None,
            },
            &ranges,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("`s.a`") && e.to_string().contains("(0, 10]"),
            "{e}"
        );
        let e = check_fields(
            &S {
                a: 1.0,
                n: 9,
                o: None,
            },
            &ranges,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("`s.n`") && e.to_string().contains("bounded"),
            "{e}"
        );
        let e = check_fields(
            &S {
                a: 1.0,
                n: 2,
                o: Some(0),
            },
            &ranges,
        )
        .unwrap_err();
        assert!(e.to_string().contains("`s.o`"), "{e}");
    }
}
