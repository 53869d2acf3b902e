//! What every settings type of marus shares: the error that names the bad key, and the value checks most
//! settings need. Each type with settings (the safety envelope, the OpenIGTLink and ROS devices, the
//! controller, the run) owns its serde, its defaults and a `validate()` returning [`InvalidSetting`] with the
//! key relative to its own table; a file that composes them (`SYSTEM.toml`, a scenario) prefixes the table
//! with [`InvalidSetting::under`], so the message names the key as the user wrote it.

/// A setting whose value cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` {problem}")]
pub struct InvalidSetting {
    /// The dotted key, e.g. `limits.max_force_n`.
    pub key: String,
    /// What is wrong with the value, phrased to follow the key.
    pub problem: String,
}

impl InvalidSetting {
    /// `key` and what is wrong with it.
    pub fn new(key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            problem: problem.into(),
        }
    }

    /// The same error with its key inside `table` (`max_force_n` -> `limits.max_force_n`).
    #[must_use]
    pub fn under(self, table: &str) -> Self {
        Self {
            key: format!("{table}.{}", self.key),
            problem: self.problem,
        }
    }
}

/// `value` must be finite and above zero.
pub fn positive(key: &str, value: f64) -> Result<(), InvalidSetting> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidSetting::new(
            key,
            format!("must be a finite number > 0, got {value}"),
        ))
    }
}

/// `value` must be finite and at least `min`.
pub fn at_least(key: &str, value: f64, min: f64, unit: &str) -> Result<(), InvalidSetting> {
    if value.is_finite() && value >= min {
        Ok(())
    } else {
        Err(InvalidSetting::new(
            key,
            format!("must be at least {min} {unit}, got {value}"),
        ))
    }
}

/// `value` must lie in `range`.
pub fn within<T>(key: &str, value: T, range: std::ops::RangeInclusive<T>) -> Result<(), InvalidSetting>
where
    T: Copy + PartialOrd + std::fmt::Display,
{
    if range.contains(&value) {
        Ok(())
    } else {
        Err(InvalidSetting::new(
            key,
            format!("must be {}..={}, got {value}", range.start(), range.end()),
        ))
    }
}

/// `address` must be `HOST:PORT` with a port 1..=65535.
pub fn host_port(key: &str, address: &str) -> Result<(), InvalidSetting> {
    let valid = address
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0));
    if valid {
        Ok(())
    } else {
        Err(InvalidSetting::new(
            key,
            format!("must be HOST:PORT (got {address:?})"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_names_the_key_inside_its_tables() {
        let e = positive("max_force_n", -1.0)
            .expect_err("negative")
            .under("limits");
        assert_eq!(e.key, "limits.max_force_n");
        assert_eq!(
            e.to_string(),
            "`limits.max_force_n` must be a finite number > 0, got -1"
        );
        assert!(positive("x", f64::NAN).is_err());
        assert!(positive("x", 0.5).is_ok());
        assert!(at_least("spacing_mm", 0.05, 0.1, "mm").is_err());
        assert!(within("queue", 0_usize, 1..=10).is_err());
        assert!(within("queue", 10_usize, 1..=10).is_ok());
        assert!(host_port("address", "localhost:18944").is_ok());
        for bad in ["localhost", ":18944", "host:0", "host:70000"] {
            assert!(host_port("address", bad).is_err(), "{bad}");
        }
    }
}
