//! Number formatting and parsing shared by the text headers (MetaImage, NRRD, PLUS XML).

/// Formats a number so that it parses back to the same bits and reads like C's `%g` for ordinary
/// values (`1`, `0.5`, `172.641`): the shortest round-trip digits, with an exponent only for very
/// small or very large magnitudes.
pub(crate) fn format_f64(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-5..1e17).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Formats numbers separated by single spaces.
pub(crate) fn format_f64s(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format_f64(*v))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Trims the characters IGSIO's `Trim` removes (space, tab, CR, LF).
pub(crate) fn trim_igsio(s: &str) -> &str {
    s.trim_matches(|c| matches!(c, ' ' | '\t' | '\r' | '\n'))
}

/// Parses whitespace-separated numbers; `None` when any token is not a number.
pub(crate) fn parse_f64s(s: &str) -> Option<Vec<f64>> {
    s.split_ascii_whitespace()
        .map(|t| t.parse::<f64>().ok())
        .collect()
}

/// Parses whitespace-separated integers; `None` when any token is not an integer.
pub(crate) fn parse_i64s(s: &str) -> Option<Vec<i64>> {
    s.split_ascii_whitespace()
        .map(|t| t.parse::<i64>().ok())
        .collect()
}

/// Case-insensitive ASCII comparison (IGSIO's `IsEqualInsensitive`, `STRCASECMP`).
pub(crate) fn eq_ignore_case(a: &str, b: &str) -> bool {
    a.eq_ignore_ascii_case(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formatting_is_exact_and_reads_like_c() {
        assert_eq!(format_f64(1.0), "1");
        assert_eq!(format_f64(0.231_245), "0.231245");
        assert_eq!(format_f64(-98.0022), "-98.0022");
        assert_eq!(format_f64(1.5e-7), "1.5e-7");
        for v in [
            0.1 + 0.2,
            std::f64::consts::PI,
            -1e-300,
            1e300,
            123_456_789.123_456_78,
            -0.0,
            f64::MIN_POSITIVE,
        ] {
            let back: f64 = format_f64(v).parse().unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{v}");
        }
    }

    #[test]
    fn parsing_rejects_non_numbers() {
        assert_eq!(parse_f64s("1 2.5  -3e2"), Some(vec![1.0, 2.5, -300.0]));
        assert_eq!(parse_f64s("1 x"), None);
        assert_eq!(parse_i64s("820 616 21"), Some(vec![820, 616, 21]));
        assert_eq!(parse_i64s("820 6.5"), None);
        assert_eq!(trim_igsio(" \tMFA \r\n"), "MFA");
    }
}
