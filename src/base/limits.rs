//! The size bound on images: the most pixels a camera may declare and an image may decode to.
//! It is 2^28 pixels (16384 x 16384) unless the environment variable `STEREOVO_MAX_PIXELS`
//! raises (or lowers) it, so that a wrong resolution field is an error before any buffer is
//! allocated, while a user with a larger sensor can still run.

use crate::base::error::{Error, Result};

/// The bound when `STEREOVO_MAX_PIXELS` is not set: 2^28 pixels.
pub const DEFAULT_MAX_PIXELS: usize = 1 << 28;
/// The environment variable that sets the bound.
pub const MAX_PIXELS_VAR: &str = "STEREOVO_MAX_PIXELS";
/// The largest bound the variable may set (2^34 pixels, 16 GiB of 8-bit grey).
pub const MAX_PIXELS_CEILING: usize = 1 << 34;

/// The most pixels an image may have: `STEREOVO_MAX_PIXELS` if set, else [`DEFAULT_MAX_PIXELS`].
/// A value that is not a whole number in 64..=2^34 is an error naming the variable.
pub fn max_pixels() -> Result<usize> {
    match std::env::var(MAX_PIXELS_VAR) {
        Err(std::env::VarError::NotPresent) => Ok(DEFAULT_MAX_PIXELS),
        Err(std::env::VarError::NotUnicode(_)) => Err(bad_value("not text")),
        Ok(v) => parse_max_pixels(&v),
    }
}

fn parse_max_pixels(v: &str) -> Result<usize> {
    let n: usize = v
        .trim()
        .replace('_', "")
        .parse()
        .map_err(|_| bad_value(&format!("'{v}' is not a whole number of pixels")))?;
    if !(64..=MAX_PIXELS_CEILING).contains(&n) {
        return Err(bad_value(&format!(
            "{n} is outside 64..={MAX_PIXELS_CEILING}"
        )));
    }
    Ok(n)
}

fn bad_value(why: &str) -> Error {
    Error::InvalidInput(format!(
        "{MAX_PIXELS_VAR}: {why} (it bounds the pixels of an image; unset, the bound is \
         {DEFAULT_MAX_PIXELS})"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_parsed_and_bounded() {
        assert_eq!(parse_max_pixels("1000000").unwrap(), 1_000_000);
        assert_eq!(parse_max_pixels(" 1_000_000 ").unwrap(), 1_000_000);
        for bad in ["", "abc", "-5", "1e9", "10", "99999999999999999"] {
            let e = parse_max_pixels(bad).unwrap_err().to_string();
            assert!(e.contains(MAX_PIXELS_VAR), "{bad}: {e}");
        }
    }
}
