//! The range checks every group of keys uses, each with the one-line message
//! that names the key, its value and what is allowed.

/// `v` as a message shows it: as Rust writes it when that is short (`0.99`,
/// `5000`), else to 7 significant digits (`100` for 99.99999999999991) or in
/// exponent form (`1e300`, not 301 digits).
pub fn short(v: f64) -> String {
    let plain = v.to_string();
    if plain.len() <= 12 || !v.is_finite() {
        return plain;
    }
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if (1e-3..1e7).contains(&v.abs()) {
        let decimals = (6 - v.abs().log10().floor() as i32).max(0) as usize;
        trim(format!("{v:.decimals$}"))
    } else {
        let text = format!("{v:.6e}");
        match text.split_once('e') {
            Some((mantissa, exp)) => format!("{}e{exp}", trim(mantissa.to_string())),
            None => text,
        }
    }
}

/// A value no run can take, or a rule between keys broken: one line that
/// names the key, its value and what is allowed. `load` adds where the
/// value came from (`ConfigError`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Invalid {
    #[error("{key} = {} is outside [{lo}, {hi}]", short(*value))]
    Outside {
        key: String,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("{key} = {} is outside ({lo}, {hi}]", short(*value))]
    OutsideOpenLow {
        key: String,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("{key} = {} must be a finite number > 0", short(*value))]
    NotAboveZero { key: String, value: f64 },
    #[error("{key} = {} must be a finite number ≥ 0", short(*value))]
    Negative { key: String, value: f64 },
    #[error("{key} = {} must be a finite number", short(*value))]
    NotFinite { key: String, value: f64 },
    #[error("{key} = {value} must be at least {lo}")]
    TooFew { key: String, value: u64, lo: u64 },
    #[error("{key} = {value} is outside [{lo}, {hi}]")]
    CountOutside {
        key: String,
        value: u64,
        lo: u64,
        hi: u64,
    },
    /// Keys of a group that mean nothing to this run (`applies`).
    #[error("{0}")]
    Inapplicable(String),
    /// `bins` and `intervals` that do not describe a table over the env's observations.
    #[error(transparent)]
    Bins(crate::env::discretize::DiscretizeError),
    /// A rule between keys, or a value the ranges above do not describe.
    #[error("{0}")]
    Rule(String),
}

/// `key` must lie in [lo, hi].
pub fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
    if v.is_finite() && lo <= v && v <= hi {
        return Ok(());
    }
    Err(Invalid::Outside {
        key: key.into(),
        value: v,
        lo,
        hi,
    })
}

/// `key` must lie in (lo, hi].
pub fn within_open_low(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
    if v.is_finite() && lo < v && v <= hi {
        return Ok(());
    }
    Err(Invalid::OutsideOpenLow {
        key: key.into(),
        value: v,
        lo,
        hi,
    })
}

/// `key` must be a finite number above 0.
pub fn above_zero(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        return Ok(());
    }
    Err(Invalid::NotAboveZero {
        key: key.into(),
        value: v,
    })
}

/// `key` must be a finite number, 0 or more.
pub fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 {
        return Ok(());
    }
    Err(Invalid::Negative {
        key: key.into(),
        value: v,
    })
}

/// `key` must be a finite number.
pub fn finite(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() {
        return Ok(());
    }
    Err(Invalid::NotFinite {
        key: key.into(),
        value: v,
    })
}

/// `key` must be a whole number in [lo, hi].
pub fn count(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), Invalid> {
    let key = key.to_string();
    match v {
        v if (lo..=hi).contains(&v) => Ok(()),
        value if hi == u64::MAX => Err(Invalid::TooFew { key, value, lo }),
        value => Err(Invalid::CountOutside { key, value, lo, hi }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_key_and_the_allowed_range_in_short_numbers() {
        assert_eq!(
            within("gamma", 1.5, 0.0, 1.0)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("gamma = 1.5 is outside [0, 1]")
        );
        assert_eq!(
            within_open_low("tau", 0.0, 0.0, 1.0)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("tau = 0 is outside (0, 1]")
        );
        assert_eq!(
            above_zero("learning_rate", 0.0)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("learning_rate = 0 must be a finite number > 0")
        );
        assert!(above_zero("learning_rate", f64::INFINITY).is_err());
        assert!(non_negative("max_grad_norm", -1.0).is_err() && non_negative("max_grad_norm", 0.0).is_ok());
        assert!(finite("q_init", f64::NAN).is_err());
        assert_eq!(
            count("batch_size", 0, 1, u64::MAX)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("batch_size = 0 must be at least 1")
        );
        assert_eq!(
            count("frame_stack", 17, 1, 16)
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("frame_stack = 17 is outside [1, 16]")
        );
        assert_eq!(short(99.99999999999991), "100");
        assert_eq!(short(-399.99999999999966), "-400");
        assert_eq!(short(1e300), "1e300");
        assert_eq!(short(0.333333333333333), "0.3333333");
        assert_eq!(short(1.2345678901234e-9), "1.234568e-9");
    }
}
