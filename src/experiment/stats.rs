//! The small statistics of the motion experiment: mean and sample standard deviation, and Welch's
//! unequal-variance t-test with its two-sided p-value (the paper compares its translation and rotation
//! sets with a t-test, p = 0.67).
//!
//! The p-value is the Student t tail `p = I_{ν/(ν+t²)}(ν/2, 1/2)`, with the regularised incomplete beta
//! function `I` evaluated by its continued fraction (modified Lentz) and `ln Γ` by the Lanczos
//! approximation (g = 7, 9 terms; about 15 significant digits). The p-value's relative error is below
//! 1e-10 up to ν = 1e5 (checked against mpmath; the cancellation in `ln Γ(a + b) - ln Γ(a)` grows with ν),
//! beyond the largest ν the experiment can produce (80 000, at its cap of 10 000 trials per magnitude).
//! Nothing here is worth a dependency.

use serde::{Deserialize, Serialize};

/// Mean and sample standard deviation (n - 1 in the denominator; 0 for a single value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub sd: f64,
}

impl MeanSd {
    /// Of `values`; `None` when empty or when a value is not finite.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() || !values.iter().all(|v| v.is_finite()) {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let variance = if values.len() > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Some(Self {
            mean,
            sd: variance.sqrt(),
        })
    }
}

/// Welch's t-test of two independent samples (`a` minus `b`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WelchTest {
    /// The t statistic, `(mean_a - mean_b) / sqrt(sd_a²/n_a + sd_b²/n_b)`.
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p_two_sided: f64,
    /// Size of `a`.
    pub n_a: usize,
    /// Size of `b`.
    pub n_b: usize,
}

/// Welch's t-test; `None` with fewer than two values in either sample, a non-finite value, or when both
/// samples have zero variance (t undefined).
pub fn welch_t_test(a: &[f64], b: &[f64]) -> Option<WelchTest> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let (sa, sb) = (MeanSd::of(a)?, MeanSd::of(b)?);
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (va, vb) = (sa.sd * sa.sd / na, sb.sd * sb.sd / nb);
    let se2 = va + vb;
    if se2 <= 0.0 {
        return None;
    }
    let t = (sa.mean - sb.mean) / se2.sqrt();
    let df = se2 * se2 / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    Some(WelchTest {
        t,
        df,
        p_two_sided: student_t_two_sided_p(t, df),
        n_a: a.len(),
        n_b: b.len(),
    })
}

/// `P(|T| >= |t|)` for Student's t with `df` degrees of freedom (`df > 0`); NaN for bad input.
pub fn student_t_two_sided_p(t: f64, df: f64) -> f64 {
    if !(t.is_finite() && df.is_finite() && df > 0.0) {
        return if t.is_infinite() && df > 0.0 {
            0.0
        } else {
            f64::NAN
        };
    }
    regularized_incomplete_beta(0.5 * df, 0.5, df / (df + t * t))
}

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 - x) = π / sin(πx).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).abs().ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let series = COEFFICIENTS[1..]
        .iter()
        .enumerate()
        .fold(COEFFICIENTS[0], |sum, (i, c)| sum + c / (x + (i + 1) as f64));
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + series.ln()
}

/// The regularised incomplete beta function `I_x(a, b)` for `a, b > 0`, `x` in [0, 1].
pub fn regularized_incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if !(a > 0.0 && b > 0.0) || x.is_nan() {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front = (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    // The continued fraction converges fast for x < (a + 1) / (a + b + 2); use the symmetry otherwise.
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_continued_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_continued_fraction(b, a, 1.0 - x) / b
    }
}

/// The continued fraction of `I_x(a, b)` (modified Lentz's method).
fn beta_continued_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    const EPSILON: f64 = 1e-15;
    const MAX_TERMS: usize = 500;
    let guard = |v: f64| if v.abs() < TINY { TINY } else { v };
    let mut c = 1.0;
    let mut d = 1.0 / guard(1.0 - (a + b) * x / (a + 1.0));
    let mut h = d;
    for m in 1..=MAX_TERMS {
        let m = m as f64;
        let m2 = 2.0 * m;
        // Even step.
        let even = m * (b - m) * x / ((a - 1.0 + m2) * (a + m2));
        d = 1.0 / guard(1.0 + even * d);
        c = guard(1.0 + even / c);
        h *= d * c;
        // Odd step.
        let odd = -(a + m) * (a + b + m) * x / ((a + m2) * (a + 1.0 + m2));
        d = 1.0 / guard(1.0 + odd * d);
        c = guard(1.0 + odd / c);
        let step = d * c;
        h *= step;
        if (step - 1.0).abs() < EPSILON {
            break;
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tolerance: f64) -> bool {
        (a - b).abs() <= tolerance
    }

    #[test]
    fn ln_gamma_matches_factorials_and_half_integers() {
        // Γ(n) = (n - 1)!, Γ(1/2) = √π, Γ(5/2) = 3√π / 4.
        let mut factorial: f64 = 1.0;
        for n in 1..=20 {
            assert!(close(ln_gamma(f64::from(n)), factorial.ln(), 1e-12), "n = {n}");
            factorial *= f64::from(n);
        }
        let sqrt_pi = std::f64::consts::PI.sqrt();
        assert!(close(ln_gamma(0.5), sqrt_pi.ln(), 1e-13));
        assert!(close(ln_gamma(2.5), (0.75 * sqrt_pi).ln(), 1e-13));
        // Reflection branch: Γ(0.25) = 3.625609908221908...
        assert!(close(ln_gamma(0.25), 3.625_609_908_221_908_f64.ln(), 1e-12));
    }

    #[test]
    fn incomplete_beta_matches_closed_forms() {
        for &x in &[0.0, 0.05, 0.3, 0.5, 0.77, 0.99, 1.0] {
            // I_x(1, 1) = x; I_x(a, 1) = x^a; I_x(1, b) = 1 - (1 - x)^b.
            assert!(close(regularized_incomplete_beta(1.0, 1.0, x), x, 1e-13));
            assert!(close(
                regularized_incomplete_beta(3.5, 1.0, x),
                x.powf(3.5),
                1e-13
            ));
            assert!(close(
                regularized_incomplete_beta(1.0, 4.0, x),
                1.0 - (1.0 - x).powi(4),
                1e-13
            ));
        }
        // Symmetry I_x(a, b) = 1 - I_{1-x}(b, a), on both sides of the switch point.
        for &x in &[0.1, 0.4, 0.6, 0.9] {
            let sum =
                regularized_incomplete_beta(2.5, 7.0, x) + regularized_incomplete_beta(7.0, 2.5, 1.0 - x);
            assert!(close(sum, 1.0, 1e-13), "x = {x}: {sum}");
        }
    }

    #[test]
    fn student_t_p_values_match_closed_forms_and_tables() {
        let pi = std::f64::consts::PI;
        for &t in &[0.0, 0.3, 1.0, 2.0, 5.0, 30.0] {
            // ν = 1 (Cauchy): p = 1 - 2 atan(t) / π.
            let cauchy = 1.0 - 2.0 * f64::atan(t) / pi;
            assert!(close(student_t_two_sided_p(t, 1.0), cauchy, 1e-12), "t = {t}");
            // ν = 2: p = 1 - t / sqrt(2 + t²).
            let two = 1.0 - t / (2.0 + t * t).sqrt();
            assert!(close(student_t_two_sided_p(t, 2.0), two, 1e-12), "t = {t}");
            // ν = 3: p = 1 - (2/π) (atan(u) + u / (1 + u²)), u = t / √3.
            let u = t / 3.0_f64.sqrt();
            let three = 1.0 - 2.0 / pi * (u.atan() + u / (1.0 + u * u));
            assert!(close(student_t_two_sided_p(t, 3.0), three, 1e-12), "t = {t}");
            // Symmetric in t.
            assert!(close(
                student_t_two_sided_p(-t, 7.5),
                student_t_two_sided_p(t, 7.5),
                1e-15
            ));
        }
        // Two-sided critical values of the standard t table: p = 0.05 at 12.706 (ν = 1), 2.228 (ν = 10),
        // 2.042 (ν = 30); p = 0.01 at 4.032 (ν = 5).
        for (t, df, p) in [
            (12.706_204_736, 1.0, 0.05),
            (2.228_138_852, 10.0, 0.05),
            (2.042_272_456, 30.0, 0.05),
            (4.032_142_984, 5.0, 0.01),
        ] {
            let got = student_t_two_sided_p(t, df);
            assert!(close(got, p, 2e-9), "t = {t}, df = {df}: {got}");
        }
        // Large ν, up to the experiment's largest (mpmath's betainc at 40 digits): near the normal
        // limit 0.05 at the normal's 1.959964, but not at it.
        for (t, df, p) in [
            (1.959_963_985, 1e4, 0.050_027_730_520_701),
            (1.959_963_985, 8e4, 0.050_003_466_151_791_4),
            (2.0, 1e5, 0.045_502_963_457_506_5),
        ] {
            let got = student_t_two_sided_p(t, df);
            assert!(close(got, p, 1e-10 * p), "t = {t}, df = {df}: {got}");
        }
        assert!(close(student_t_two_sided_p(0.0, 4.0), 1.0, 1e-15));
        assert!(student_t_two_sided_p(1.0, 0.0).is_nan());
    }

    #[test]
    fn welch_test_reduces_to_student_and_computes_satterthwaite() {
        // Equal sizes and variances: t is Student's pooled t and df = 2n - 2.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [3.0, 4.0, 5.0, 6.0, 7.0];
        let w = welch_t_test(&a, &b).expect("a valid test");
        // Means 3 and 5, variances 2.5: t = -2 / sqrt(2.5/5 + 2.5/5) = -2.
        assert!(close(w.t, -2.0, 1e-12), "{}", w.t);
        assert!(close(w.df, 8.0, 1e-12), "{}", w.df);
        // Two-sided p for |t| = 2, ν = 8: 0.0805162380 (mpmath).
        assert!(close(w.p_two_sided, 0.080_516_238, 1e-8), "{}", w.p_two_sided);
        // Unequal variances and sizes, by hand: a: mean 2, var 1 (n = 3); b: mean 10, var 104/4 = 26
        // (n = 5). se² = 1/3 + 26/5 = 5.53333; t = -8 / 2.352304 = -3.400921;
        // df = se⁴ / ((1/3)² / 2 + (26/5)² / 4) = 30.61778 / 6.81556 = 4.492338;
        // p = I_{df/(df+t²)}(df/2, 1/2) = 0.0227369431811 (mpmath's betainc at 40 digits).
        let a = [1.0, 2.0, 3.0];
        let b = [4.0, 6.0, 10.0, 14.0, 16.0];
        let w = welch_t_test(&a, &b).expect("a valid test");
        assert!(close(w.t, -8.0 / (1.0 / 3.0 + 26.0 / 5.0_f64).sqrt(), 1e-12));
        assert!(close(w.t, -3.400_921_207_590_81, 1e-12), "{}", w.t);
        let se2: f64 = 1.0 / 3.0 + 26.0 / 5.0;
        let df = se2 * se2 / ((1.0 / 3.0_f64).powi(2) / 2.0 + (26.0 / 5.0_f64).powi(2) / 4.0);
        assert!(
            close(w.df, df, 1e-12) && close(w.df, 4.492_337_789_370_72, 1e-12),
            "{}",
            w.df
        );
        assert!(
            close(w.p_two_sided, 0.022_736_943_181_070_1, 1e-12),
            "{}",
            w.p_two_sided
        );
        assert!(welch_t_test(&[1.0], &b).is_none());
        assert!(welch_t_test(&[2.0, 2.0], &[3.0, 3.0]).is_none());
    }

    #[test]
    fn mean_sd_uses_the_sample_deviation() {
        let s = MeanSd::of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).expect("values");
        assert!(close(s.mean, 5.0, 1e-15));
        assert!(close(s.sd, (32.0_f64 / 7.0).sqrt(), 1e-15));
        assert!(MeanSd::of(&[]).is_none());
        assert!(MeanSd::of(&[1.0, f64::NAN]).is_none());
        assert!(close(MeanSd::of(&[3.0]).expect("one value").sd, 0.0, 0.0));
    }
}
