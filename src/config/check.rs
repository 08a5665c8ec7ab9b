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

/// `key` must lie in [lo, hi].
pub fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if v.is_finite() && lo <= v && v <= hi {
        Ok(())
    } else {
        Err(format!("{key} = {} is outside [{lo}, {hi}]", short(v)))
    }
}

/// `key` must lie in (lo, hi].
pub fn within_open_low(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), String> {
    if v.is_finite() && lo < v && v <= hi {
        Ok(())
    } else {
        Err(format!("{key} = {} is outside ({lo}, {hi}]", short(v)))
    }
}

/// `key` must be a finite number above 0.
pub fn above_zero(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{key} = {} must be a finite number > 0", short(v)))
    }
}

/// `key` must be a finite number, 0 or more.
pub fn non_negative(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(format!("{key} = {} must be a finite number ≥ 0", short(v)))
    }
}

/// `key` must be a finite number.
pub fn finite(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(format!("{key} = {} must be a finite number", short(v)))
    }
}

/// `key` must be a whole number in [lo, hi].
pub fn count(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), String> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else if hi == u64::MAX {
        Err(format!("{key} = {v} must be at least {lo}"))
    } else {
        Err(format!("{key} = {v} is outside [{lo}, {hi}]"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_key_and_the_allowed_range_in_short_numbers() {
        assert_eq!(
            within("gamma", 1.5, 0.0, 1.0).err().as_deref(),
            Some("gamma = 1.5 is outside [0, 1]")
        );
        assert_eq!(
            within_open_low("tau", 0.0, 0.0, 1.0).err().as_deref(),
            Some("tau = 0 is outside (0, 1]")
        );
        assert_eq!(
            above_zero("learning_rate", 0.0).err().as_deref(),
            Some("learning_rate = 0 must be a finite number > 0")
        );
        assert!(above_zero("learning_rate", f64::INFINITY).is_err());
        assert!(non_negative("max_grad_norm", -1.0).is_err() && non_negative("max_grad_norm", 0.0).is_ok());
        assert!(finite("q_init", f64::NAN).is_err());
        assert_eq!(
            count("batch_size", 0, 1, u64::MAX).err().as_deref(),
            Some("batch_size = 0 must be at least 1")
        );
        assert_eq!(
            count("frame_stack", 17, 1, 16).err().as_deref(),
            Some("frame_stack = 17 is outside [1, 16]")
        );
        assert_eq!(short(99.99999999999991), "100");
        assert_eq!(short(-399.99999999999966), "-400");
        assert_eq!(short(1e300), "1e300");
        assert_eq!(short(0.333333333333333), "0.3333333");
        assert_eq!(short(1.2345678901234e-9), "1.234568e-9");
    }
}
